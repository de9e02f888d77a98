//! `params.csv`: every accepted run-time parameter change (`hil tune`), one row per key,
//! `tick,key,old,new,who`. Values are printed shortest-exact, so `hil replay` applies the
//! very numbers the controller ran with. The file appears with the run's first change; the
//! rows of one change are written in one piece.
use std::io::Write;
use std::path::Path;

use hil_interfaces::TuneAck;

/// File name in the run folder.
pub const PARAMS_CSV: &str = "params.csv";
/// Its header line.
pub const PARAMS_HEADER: &str = "tick,key,old,new,who";

/// One recorded change of one key.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamChange {
    /// The first tick computed with `new`.
    pub tick: u64,
    /// Full scenario key (`controller.circ.k1`).
    pub key: String,
    /// Value before.
    pub old: f64,
    /// Value from `tick` on.
    pub new: f64,
    /// Who asked (`hil tune`'s request).
    pub who: String,
}

/// The rows of an accepted answer (empty for a refusal).
pub fn rows(ack: &TuneAck) -> String {
    if ack.accepted != 1 {
        return String::new();
    }
    ack.changes()
        .map(|(key, old, new)| format!("{},{key},{old},{new},tune/{}\n", ack.effective_tick, ack.request_id))
        .collect()
}

/// Appends the rows of `ack` to `dir/params.csv` (created with its header on the first).
pub fn append(dir: &Path, ack: &TuneAck) -> std::io::Result<()> {
    let text = rows(ack);
    if text.is_empty() {
        return Ok(());
    }
    let path = dir.join(PARAMS_CSV);
    let fresh = !path.exists();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    let text = if fresh { format!("{PARAMS_HEADER}\n{text}") } else { text };
    f.write_all(text.as_bytes())?;
    f.sync_data()
}

/// The changes of `params.csv` text, in tick order; `Err` names the bad line.
pub fn parse(text: &str) -> Result<Vec<ParamChange>, String> {
    let mut lines = text.split_inclusive('\n');
    match lines.next() {
        Some(h) if h.trim_end() == PARAMS_HEADER => {}
        other => return Err(format!("{PARAMS_CSV}: header {:?}, expected {PARAMS_HEADER:?}", other.unwrap_or(""))),
    }
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let Some(line) = line.strip_suffix('\n') else {
            return Err(format!("{PARAMS_CSV}: line {n} is torn (no line end)"));
        };
        let f: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| format!("{PARAMS_CSV}: line {n}: {what} in {line:?}");
        if f.len() != 5 {
            return Err(bad("expected 5 fields"));
        }
        let num = |s: &str| s.parse::<f64>().map_err(|_| bad("not a number"));
        out.push(ParamChange {
            tick: f[0].parse().map_err(|_| bad("bad tick"))?,
            key: f[1].to_string(),
            old: num(f[2])?,
            new: num(f[3])?,
            who: f[4].to_string(),
        });
    }
    out.sort_by_key(|c| c.tick);
    Ok(out)
}

/// The changes grouped by tick: each group was one request, applied at one tick.
pub fn by_tick(changes: &[ParamChange]) -> Vec<(u64, Vec<(&str, f64)>)> {
    let mut groups: Vec<(u64, Vec<(&str, f64)>)> = Vec::new();
    for c in changes {
        match groups.last_mut() {
            Some((t, g)) if *t == c.tick => g.push((&c.key, c.new)),
            _ => groups.push((c.tick, vec![(&c.key, c.new)])),
        }
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use hil_interfaces::tune_key;

    #[test]
    fn rows_round_trip_exactly_and_a_torn_line_is_refused() {
        let mut ack = TuneAck { accepted: 1, effective_tick: 1234, request_id: 9, count: 2, ..TuneAck::default() };
        (ack.keys[0], ack.old[0], ack.new[0]) = (tune_key("controller.circ.k1"), 1800.0, 0.1 + 0.2);
        (ack.keys[1], ack.old[1], ack.new[1]) = (tune_key("controller.circ.k2"), 600.0, 1.0 / 3.0);
        let text = format!("{PARAMS_HEADER}\n{}", rows(&ack));
        let got = parse(&text).unwrap();
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].tick, got[0].key.as_str(), got[0].old), (1234, "controller.circ.k1", 1800.0));
        assert_eq!((got[0].new.to_bits(), got[1].new.to_bits()), ((0.1f64 + 0.2).to_bits(), (1.0f64 / 3.0).to_bits()));
        assert_eq!(got[1].who, "tune/9");
        assert_eq!(
            by_tick(&got),
            vec![(1234, vec![("controller.circ.k1", 0.1 + 0.2), ("controller.circ.k2", 1.0 / 3.0)])]
        );
        assert!(parse(text.trim_end()).unwrap_err().contains("line 3 is torn"));
        assert!(parse("tick,x\n").is_err());
        assert_eq!(rows(&TuneAck::refused(1, "no")), "");
    }
}
