#!/usr/bin/env bash
# A real one-node Slurm cluster on this machine, for the sweep tests (toolchain.md §G):
#   eval "$(scripts/slurm-local.sh start)"   installs slurmctld, slurmd, slurm-client and munge
#                                           (apt, once), starts them with all state under
#                                           $DRMARL_SLURM_DIR (default: a new temp folder) and
#                                           prints `export SLURM_CONF=...` and DRMARL_SLURM_DIR
#   scripts/slurm-local.sh stop [DIR]        stops the daemons it started (by their pid files)
#   scripts/slurm-local.sh status [DIR]      sinfo
# Needs root (or sudo) to install and to run the daemons; without, `start` says so and exits 1.
# Only `export` lines go to stdout.
set -euo pipefail
log() { echo "slurm-local: $*" >&2; }
cmd="${1:-}"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"

case "$cmd" in
  start)
    if [ -n "$SUDO" ] && ! sudo -n true 2>/dev/null; then
      log "error: a local Slurm needs root or sudo (to install packages and run slurmd)"; exit 1
    fi
    if ! { command -v slurmctld && command -v slurmd && command -v sbatch && command -v munged; } >/dev/null 2>&1; then
      log "installing slurmctld slurmd slurm-client munge (apt, once)"
      apt_log="$(mktemp /tmp/drmarl-slurm-apt.XXXXXX.log)"
      if ! { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq slurmctld slurmd slurm-client munge; } >"$apt_log" 2>&1; then
        tail -20 "$apt_log" >&2; log "error: apt could not install Slurm (log: $apt_log)"; exit 1
      fi
    fi
    D="${DRMARL_SLURM_DIR:-$(mktemp -d /tmp/drmarl-slurm.XXXXXX)}"
    mkdir -p "$D/state" "$D/spool" "$D/log"
    H="$(hostname)"
    # munge authenticates every Slurm message; one daemon serves the machine.
    [ -f /etc/munge/munge.key ] || $SUDO mungekey -c >&2
    if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
      $SUDO mkdir -p /run/munge && $SUDO chown munge:munge /run/munge
      $SUDO su -s /bin/sh munge -c munged >&2
      sleep 1
    fi
    cat > "$D/slurm.conf" <<CONF
ClusterName=drmarl
SlurmctldHost=$H
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$D/state
SlurmdSpoolDir=$D/spool
SlurmctldPidFile=$D/slurmctld.pid
SlurmdPidFile=$D/slurmd.pid
SlurmctldLogFile=$D/log/ctld.log
SlurmdLogFile=$D/log/d.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MinJobAge=300
NodeName=$H CPUs=$(nproc) State=UNKNOWN
PartitionName=main Nodes=$H Default=YES MaxTime=INFINITE State=UP
CONF
    export SLURM_CONF="$D/slurm.conf"
    $SUDO env SLURM_CONF="$SLURM_CONF" slurmctld -f "$SLURM_CONF" >&2
    $SUDO env SLURM_CONF="$SLURM_CONF" slurmd -f "$SLURM_CONF" >&2
    for _ in $(seq 1 60); do
      if sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
        log "cluster up in $D (node $H, $(nproc) CPUs)"
        echo "export SLURM_CONF=$SLURM_CONF"
        echo "export DRMARL_SLURM_DIR=$D"
        exit 0
      fi
      sleep 0.5
    done
    log "error: the node did not come up within 30 s; logs in $D/log"
    tail -5 "$D/log/ctld.log" "$D/log/d.log" >&2 || true
    exit 1
    ;;
  stop)
    D="${2:-${DRMARL_SLURM_DIR:-}}"
    [ -n "$D" ] || { log "error: which cluster? give its folder or set DRMARL_SLURM_DIR"; exit 2; }
    for pidfile in "$D/slurmd.pid" "$D/slurmctld.pid"; do
      if [ -f "$pidfile" ]; then
        $SUDO kill "$(cat "$pidfile")" 2>/dev/null || true
      fi
    done
    log "stopped the cluster of $D"
    ;;
  status)
    D="${2:-${DRMARL_SLURM_DIR:-}}"
    [ -n "$D" ] || { log "error: which cluster? give its folder or set DRMARL_SLURM_DIR"; exit 2; }
    SLURM_CONF="$D/slurm.conf" sinfo
    ;;
  *)
    log "usage: $0 start | stop [DIR] | status [DIR]"; exit 2 ;;
esac
