#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for the launcher=slurm tests (tests/test_slurm.py) and for trying
# a sweep by hand. Debian's packages, daemons started by hand (no systemd needed), run as root:
#
#   sudo scripts/slurm_cluster.sh start    # installs what is missing, writes the config, starts the daemons
#   sudo scripts/slurm_cluster.sh status   # what runs, and the node and partitions
#   sudo scripts/slurm_cluster.sh stop     # cancels every job, stops the daemons; nothing is left running
#
# start and stop are idempotent and print what they do. The config goes to /etc/slurm/slurm.conf, marked as
# written here; a slurm.conf without the mark (a real cluster's) is never touched: start refuses instead.
# Partitions: debug (the default; never preempted), preemptible (requeued when a job of urgent needs its
# CPUs: PreemptMode=REQUEUE) and urgent (PriorityTier 10). The node is named localhost and declares
# RDR_SLURM_CPUS CPUs (default: the real cores, at least 8; SlurmdParameters=config_overrides lets it
# declare more), so that the tests' small jobs run side by side; memory is the machine's (slurmd -C).
set -euo pipefail

CONF=/etc/slurm/slurm.conf
MARK="# Written by the RDR platform's scripts/slurm_cluster.sh: a one-node test cluster."
PIDS=/run/slurm
MUNGE_PID=/run/munge/munged.pid
CTLD_PID=$PIDS/slurmctld.pid
SLURMD_PID=$PIDS/slurmd.pid
LOGS=/var/log/slurm
PACKAGES=(slurmctld slurmd slurm-client munge)

say() { echo "slurm_cluster: $*"; }
fail() { echo "slurm_cluster: $*" >&2; exit 1; }

running() {  # running PIDFILE: the daemon named in the pid file is alive
  [[ -s $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null
}

need_root() {
  [[ $(id -u) -eq 0 ]] || fail "needs root (apt-get, munged, slurmd): run it with sudo"
}

install_packages() {
  local missing=()
  for tool in slurmctld slurmd sbatch munged; do
    command -v "$tool" >/dev/null || missing+=("$tool")
  done
  if [[ ${#missing[@]} -eq 0 ]]; then
    say "installed already: $(slurmctld -V) and munge $(dpkg-query -W -f '${Version}' munge 2>/dev/null)"
    return
  fi
  say "installing ${PACKAGES[*]} (missing: ${missing[*]})"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null
  say "installed $(slurmctld -V)"
}

munge_key() {
  if [[ -s /etc/munge/munge.key ]]; then
    return
  fi
  mkdir -p /etc/munge
  mungekey --create --keyfile /etc/munge/munge.key  # Debian 12 has no create-munge-key
  chown munge:munge /etc/munge/munge.key
  chmod 400 /etc/munge/munge.key
  say "created the munge key /etc/munge/munge.key"
}

node_line() {
  # slurmd -C: "NodeName=host CPUs=2 Boards=1 SocketsPerBoard=1 CoresPerSocket=2 ThreadsPerCore=1 RealMemory=24105"
  local probe real cpus memory
  probe=$(slurmd -C | head -1)
  real=$(sed -n 's/.* CPUs=\([0-9]*\).*/\1/p' <<<"$probe")
  memory=$(sed -n 's/.* RealMemory=\([0-9]*\).*/\1/p' <<<"$probe")
  cpus=${RDR_SLURM_CPUS:-$(( real > 8 ? real : 8 ))}
  echo "NodeName=localhost NodeAddr=127.0.0.1 CPUs=$cpus Boards=1 SocketsPerBoard=1 CoresPerSocket=$cpus" \
       "ThreadsPerCore=1 RealMemory=$memory State=UNKNOWN"
}

write_config() {
  if [[ -e $CONF ]] && ! grep -qxF "$MARK" "$CONF"; then
    fail "$CONF exists and was not written by this script: this machine has a SLURM of its own; use it" \
         "(tests/test_slurm.py runs against any cluster with a localhost node), or move $CONF away first"
  fi
  local new
  new=$(cat <<EOF
$MARK
ClusterName=rdr-local
SlurmctldHost=localhost
SlurmUser=slurm
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=$CTLD_PID
SlurmdPidFile=$SLURMD_PID
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
# no cgroups (containers, no systemd): processes tracked by their parents, tasks not confined
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmdParameters=config_overrides
# no slurmdbd: sacct has nothing to report, which is how the launcher's watchdog is tested
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
PreemptType=preempt/partition_prio
PreemptMode=REQUEUE
$(node_line)
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP PriorityTier=1 PreemptMode=OFF
PartitionName=preemptible Nodes=localhost MaxTime=INFINITE State=UP PriorityTier=1 PreemptMode=REQUEUE
PartitionName=urgent Nodes=localhost MaxTime=INFINITE State=UP PriorityTier=10 PreemptMode=OFF
EOF
)
  if [[ -e $CONF ]] && [[ "$(cat "$CONF")" == "$new" ]]; then
    say "config unchanged: $CONF"
    return 1
  fi
  mkdir -p "$(dirname "$CONF")"
  printf '%s\n' "$new" >"$CONF"
  say "wrote $CONF ($(grep '^NodeName' "$CONF" | sed 's/ State=UNKNOWN//'))"
}

prepare_dirs() {
  mkdir -p "$PIDS" "$LOGS" /var/spool/slurmctld /var/spool/slurmd /run/munge /var/log/munge /var/lib/munge
  chown slurm:slurm "$PIDS" "$LOGS" /var/spool/slurmctld
  chown munge:munge /run/munge /var/log/munge /var/lib/munge
  chmod 755 /run/munge
}

start_daemon() {  # start_daemon NAME PIDFILE COMMAND...
  local name=$1 pidfile=$2
  shift 2
  if running "$pidfile"; then
    say "$name runs already (pid $(cat "$pidfile"))"
    return
  fi
  "$@"
  for _ in $(seq 50); do
    running "$pidfile" && break
    sleep 0.2
  done
  running "$pidfile" || fail "$name did not start; see its log in $LOGS or /var/log/munge"
  say "started $name (pid $(cat "$pidfile"))"
}

wait_for_node() {
  local state=""
  for _ in $(seq 60); do
    state=$(sinfo -h -n localhost -o %T 2>/dev/null | head -1 || true)
    case $state in
      idle*|mixed*|allocated*|completing*) say "node localhost is $state; partitions: $(sinfo -h -o %P | tr '\n' ' ')"
                                           return ;;
      down*|drain*) scontrol update NodeName=localhost State=RESUME >/dev/null 2>&1 || true ;;
    esac
    sleep 0.5
  done
  fail "node localhost did not come up (state: ${state:-none}); see $LOGS/slurmctld.log and $LOGS/slurmd.log"
}

start() {
  need_root
  install_packages
  munge_key
  local changed=0
  write_config && changed=1
  prepare_dirs
  if [[ $changed -eq 1 ]] && { running "$CTLD_PID" || running "$SLURMD_PID"; }; then
    say "the config changed: restarting the SLURM daemons"
    stop_slurm_daemons
  fi
  start_daemon munged "$MUNGE_PID" runuser -u munge -- /usr/sbin/munged
  start_daemon slurmctld "$CTLD_PID" slurmctld
  start_daemon slurmd "$SLURMD_PID" slurmd -N localhost
  wait_for_node
}

cancel_jobs() {
  local jobs
  jobs=$(squeue -h -o %A 2>/dev/null | sort -u | tr '\n' ' ' || true)
  if [[ -z ${jobs// /} ]]; then
    return
  fi
  say "cancelling jobs: $jobs"
  # shellcheck disable=SC2086
  scancel $jobs 2>/dev/null || true
  for _ in $(seq 120); do
    [[ -z $(squeue -h -t running,completing,suspended -o %A 2>/dev/null) ]] && return
    sleep 0.5
  done
  say "warning: jobs still ending after 60 s: $(squeue -h -o '%A %T' | tr '\n' ' ')"
}

stop_daemon() {  # stop_daemon NAME PIDFILE
  local pid
  running "$2" || return 0
  pid=$(cat "$2")
  kill -TERM "$pid"
  for _ in $(seq 100); do
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  if kill -0 "$pid" 2>/dev/null; then
    kill -KILL "$pid"
    say "killed $1 (pid $pid), which did not stop within 10 s"
  else
    say "stopped $1 (pid $pid)"
  fi
  rm -f "$2"
}

stop_slurm_daemons() {
  stop_daemon slurmd "$SLURMD_PID"
  stop_daemon slurmctld "$CTLD_PID"
}

stop() {
  need_root
  if running "$CTLD_PID"; then
    cancel_jobs
  fi
  stop_slurm_daemons
  stop_daemon munged "$MUNGE_PID"
  local left=""
  for name in slurmctld slurmd slurmstepd munged; do
    left+=$(pgrep -x "$name" | sed "s/\$/ ($name)/" | tr '\n' ' ' || true)
  done
  if [[ -n $left ]]; then
    fail "still running after stop: pids $left"
  fi
  say "nothing of SLURM or munge runs"
}

status() {
  for daemon in "munged $MUNGE_PID" "slurmctld $CTLD_PID" "slurmd $SLURMD_PID"; do
    set -- $daemon
    if running "$2"; then say "$1 runs (pid $(cat "$2"))"; else say "$1 is not running"; fi
  done
  if running "$CTLD_PID"; then
    sinfo -o '%P %a %D %T %c %m' || true
    squeue || true
  fi
}

case ${1:-} in
  start) start ;;
  stop) stop ;;
  status) status ;;
  *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
