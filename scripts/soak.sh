#!/usr/bin/env bash
# Real-time soak: one `hil run` of SECS seconds (default 600 = 10 min), printing at the end
# the samples lost, the RSS growth of every service, the deadline misses and the longest run
# of them, whether the record is complete (every tick in ticks.csv), and the misses against
# the host's own limit: `hil host-limit` (the bare timer woken early as the plant is, and
# the IPC round trip, with the same settings) for HOST_SECS seconds (default SECS/20, at
# least 10) just before and just after the run; the ratio is the run's miss share over the
# mean of the two timer shares (`hil bench` judges it ≤ 1.5).
#
#   scripts/soak.sh            # 10 minutes
#   SECS=30 scripts/soak.sh    # a quick check of the script itself
#   HIL=target/release/hil OUT=/tmp/soak SECS=600 scripts/soak.sh -- --set realtime.priority=80
#
# Exit status: 0 when the run completed, lost no sample and the record is complete, else 1.
set -euo pipefail
SECS=${SECS:-600}
HIL=${HIL:-$(dirname "$0")/../target/release/hil}
OUT=${OUT:-$(mktemp -d /tmp/hil-soak.XXXXXX)}
mkdir -p "$OUT"
DOMAIN=soak$$x$(date +%s)
EVERY=${EVERY:-5}
HOST_SECS=${HOST_SECS:-$(( SECS / 20 > 10 ? SECS / 20 : 10 ))}
[ "${1:-}" = "--" ] && shift
[ -x "$HIL" ] || { echo "soak: no hil binary at $HIL (cargo build --release)" >&2; exit 2; }
# hil run refuses a folder holding a record: said before the host's limit is measured
for f in summary.json ticks.csv run.mcap params.csv scenario.toml; do
    [ -e "$OUT/$f" ] && { echo "soak: $OUT holds a run's record already ($f): choose another OUT" >&2; exit 2; }
done

echo "soak: the host's limit before the run (${HOST_SECS} s)"
"$HIL" host-limit --seconds "$HOST_SECS" --json "$@" >"$OUT/host-limit-before.json"

echo "soak: ${SECS} s real time, domain $DOMAIN, output $OUT"
"$HIL" run --mode realtime --duration "$SECS" --domain "$DOMAIN" --out "$OUT" "$@" \
    >"$OUT/soak.stdout" 2>"$OUT/soak.stderr" &
LAUNCHER=$!

rss_kb() { awk '/^VmRSS:/ {print $2}' "/proc/$1/status" 2>/dev/null || true; }
declare -A PID FIRST LAST
sleep 2
for s in plant controller trajectory logger; do
    PID[$s]=$(pgrep -f " $s --domain $DOMAIN " | head -1 || true)
    [ -n "${PID[$s]}" ] || { echo "soak: no $s process in $DOMAIN" >&2; }
done
# RSS after the start (the logger's record buffers grow from here), then every EVERY s
while kill -0 "$LAUNCHER" 2>/dev/null; do
    for s in plant controller trajectory logger; do
        p=${PID[$s]:-}
        [ -n "$p" ] || continue
        r=$(rss_kb "$p")
        [ -n "$r" ] || continue
        [ -n "${FIRST[$s]:-}" ] || FIRST[$s]=$r
        LAST[$s]=$r
    done
    sleep "$EVERY"
done
set +e
wait "$LAUNCHER"
RC=$?
set -e
echo "soak: the host's limit after the run (${HOST_SECS} s)"
"$HIL" host-limit --seconds "$HOST_SECS" --json "$@" >"$OUT/host-limit-after.json"

echo "soak: hil run exited with $RC"
echo "RSS (kB)      first     last   growth"
for s in plant controller trajectory logger; do
    f=${FIRST[$s]:-0}; l=${LAST[$s]:-0}
    printf "%-11s %8s %8s %8s\n" "$s" "$f" "$l" "$((l - f))"
done
python3 - "$OUT" "$RC" <<'PY'
import csv, json, sys
out, rc = sys.argv[1], int(sys.argv[2])
s = json.load(open(f"{out}/summary.json"))
t = s["timing"]
rows = 0
last = -1
gaps = 0
with open(f"{out}/ticks.csv") as f:
    for r in csv.DictReader(f):
        k = int(r["tick"])
        if k != last + 1:
            gaps += 1
        last = k
        rows += 1
lost = s["samples"]["lost"]
print(f"end {s['end_reason']}  ticks {s['ticks']}/{s['ticks_planned']}")
print(f"samples lost {lost}")
print(f"deadline misses {t['deadline_misses']}  longest run {t['max_consecutive_misses']}")
complete = rows == s["ticks"] and gaps == 0
print(f"record: {rows} rows in ticks.csv for {s['ticks']} ticks, {gaps} gaps: {'complete' if complete else 'INCOMPLETE'}")
# the host's limit: the timer shares of before and after, pooled; a timer that never woke too
# late counts as one late wake-up (as `hil bench` does)
hl = [json.load(open(f"{out}/host-limit-{w}.json")) for w in ("before", "after")]
wakes = sum(h["wakes"] for h in hl)
late = sum(h["late_wakes"] for h in hl)
share = late / wakes
for w, h in zip(("before", "after"), hl):
    print(f"host limit {w}: budget {h['budget_us']:.1f} µs (τ_io − IPC p50 {h['ipc_rtt_p50_us']:.1f} µs), "
          f"timer late {h['late_wakes']}/{h['wakes']} ({100 * h['timer_miss_share']:.3f} %)")
stack = t["deadline_misses"] / max(s["ticks"], 1)
print(f"deadline misses {100 * stack:.3f} % against the timer's {100 * share:.3f} %: "
      f"ratio {stack / max(share, 1 / wakes):.2f} (target ≤ 1.5)")
ok = rc == 0 and s["end_reason"] == "completed" and lost == 0 and complete
print("soak: OK" if ok else "soak: FAILED")
sys.exit(0 if ok else 1)
PY
