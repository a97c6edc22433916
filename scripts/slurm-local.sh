#!/usr/bin/env bash
# A one-node Slurm on this machine, for trying `bouncemap slurm` on a laptop and for the
# tests (tests/slurm.rs): installs Debian's slurm-wlm and munge if missing, writes a
# slurm.conf for this host (its name, CPUs and memory), starts munged, slurmctld and
# slurmd without systemd, and waits until the node is up. Idempotent: a second run
# finds the daemons running and the node idle. Needs root (the daemons and apt-get).
#
#   sudo scripts/slurm-local.sh          # then: sinfo; bouncemap slurm SWEEP.json ...
#   sudo scripts/slurm-local.sh stop     # stop the daemons
set -euo pipefail

if [ "$(id -u)" != 0 ]; then
    echo "slurm-local.sh: run as root (it installs packages and starts Slurm's daemons)" >&2
    exit 1
fi

# Stop a daemon and wait until it is gone (slurmctld saves its state first).
stop() {
    pkill -x "$1" || true
    for _ in $(seq 1 30); do pgrep -x "$1" >/dev/null || return 0; sleep 1; done
    pkill -9 -x "$1" || true
}

if [ "${1:-}" = stop ]; then
    stop slurmd
    stop slurmctld
    stop munged
    echo "slurm-local.sh: stopped"
    exit 0
fi

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null || ! command -v sbatch >/dev/null; then
    echo "slurm-local.sh: installing slurm-wlm and munge (apt-get)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends slurm-wlm munge >/dev/null
fi

host="$(hostname -s)"
cpus="$(nproc)"
# Memory Slurm may hand out (MB): all but 1 GiB for the system.
mem_mb=$(( $(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo) - 1024 ))
conf=/etc/slurm/slurm.conf
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
want="$(cat <<CONF
# Written by bouncemap's scripts/slurm-local.sh: one node, this host.
ClusterName=bouncemap-local
SlurmctldHost=${host}
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MpiDefault=none
ReturnToService=2
JobRequeue=1
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
SchedulerType=sched/backfill
# Short timeouts: a task killed at its time limit gets KillWait s after SIGTERM.
KillWait=30
MinJobAge=300
# A task that names no --mem gets its CPUs' share, not the whole node.
DefMemPerCPU=$(( mem_mb / cpus ))
NodeName=${host} CPUs=${cpus} RealMemory=${mem_mb} State=UNKNOWN
PartitionName=local Nodes=${host} Default=YES MaxTime=INFINITE State=UP
CONF
)"
if [ ! -f "$conf" ] || [ "$(cat "$conf")" != "$want" ]; then
    printf '%s\n' "$want" > "$conf"
    # A changed configuration: restart the daemons on it.
    stop slurmd
    stop slurmctld
fi

if ! pgrep -x munged >/dev/null; then
    [ -s /etc/munge/munge.key ] || { dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null; }
    chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
    chmod 0700 /etc/munge
    chmod 0400 /etc/munge/munge.key
    runuser -u munge -- /usr/sbin/munged
fi
pgrep -x slurmctld >/dev/null || slurmctld
pgrep -x slurmd >/dev/null || slurmd

# Up when the node is idle (or mixed/allocated: jobs already running).
for _ in $(seq 1 60); do
    state="$(timeout 5 sinfo -h -N -o '%T' 2>/dev/null | head -1 || true)"
    case "$state" in
        idle*|mixed*|allocated*|completing*) echo "slurm-local.sh: node $host is $state ($cpus CPUs, ${mem_mb} MB)"; exit 0 ;;
        down*|drain*) timeout 5 scontrol update nodename="$host" state=resume 2>/dev/null || true ;;
    esac
    sleep 1
done
echo "slurm-local.sh: the node did not come up; see /var/log/slurm/slurmctld.log and slurmd.log" >&2
timeout 5 sinfo -N -l >&2 || true
exit 1
