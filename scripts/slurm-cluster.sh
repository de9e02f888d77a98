#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for running `hil sweep --emit slurm` for real
# (tests/slurm.rs; Debian's slurm-wlm and munge, as root):
#   scripts/slurm-cluster.sh start   # munged, slurmctld, slurmd; waits for the node
#   scripts/slurm-cluster.sh stop    # stops the three
# Everything lives in $HIL_SLURM_DIR (default /tmp/hil-slurm); the config is
# $HIL_SLURM_DIR/slurm.conf: export SLURM_CONF to it for sbatch and sinfo.
set -euo pipefail
dir="${HIL_SLURM_DIR:-/tmp/hil-slurm}"
conf="$dir/slurm.conf"

start() {
    for b in munged slurmctld slurmd sbatch sinfo; do
        command -v "$b" >/dev/null 2>&1 || { echo "slurm-cluster: $b not found (apt-get install slurm-wlm munge)" >&2; exit 1; }
    done
    [ "$(id -u)" = 0 ] || { echo "slurm-cluster: needs root (SlurmUser=root)" >&2; exit 1; }
    mkdir -p "$dir/ctld" "$dir/spool" "$dir/log"
    cat >"$conf" <<EOF
ClusterName=hil
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
NodeName=localhost CPUs=$(nproc) State=UNKNOWN
PartitionName=hil Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
    # munged runs as the munge user, with its socket and log folders its own
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    if [ ! -s /etc/munge/munge.key ]; then
        mungekey --create --keyfile /etc/munge/munge.key
        chown munge:munge /etc/munge/munge.key
    fi
    if ! pgrep -u munge -x munged >/dev/null; then
        runuser -u munge -- munged
    fi
    SLURM_CONF="$conf" slurmctld
    SLURM_CONF="$conf" slurmd
    for _ in $(seq 1 60); do
        if [ "$(SLURM_CONF="$conf" sinfo -h -o %T 2>/dev/null | head -1)" = idle ]; then
            echo "slurm-cluster: up (SLURM_CONF=$conf)"
            return 0
        fi
        sleep 0.5
    done
    echo "slurm-cluster: the node did not come up; see $dir/log" >&2
    exit 1
}

stop() {
    local pids=()
    for f in "$dir/slurmd.pid" "$dir/slurmctld.pid" /run/munge/munged.pid; do
        if [ -s "$f" ]; then
            pids+=("$(cat "$f")")
        fi
    done
    for p in "${pids[@]}"; do
        kill "$p" 2>/dev/null || true
    done
    # gone before a next start binds the same ports
    for _ in $(seq 1 40); do
        local alive=0
        for p in "${pids[@]}"; do
            if kill -0 "$p" 2>/dev/null && [ "$(ps -o stat= -p "$p" | cut -c1)" != Z ]; then
                alive=1
            fi
        done
        [ "$alive" = 0 ] && break
        sleep 0.25
    done
    echo "slurm-cluster: stopped"
}

case "${1:-}" in
start) start ;;
stop) stop ;;
*)
    echo "usage: $0 start|stop" >&2
    exit 2
    ;;
esac
