#!/bin/sh
# A one-node Slurm cluster on this machine (controller and node on localhost), for CI and for
# trying deploy/slurm/ before a real cluster: `sh deploy/slurm/local-cluster.sh start`, then
# `export SLURM_CONF=/tmp/tinynav-slurm/slurm.conf` and sbatch as usual; `... stop` ends it.
# Needs Debian's slurm-wlm and munge (apt-get install slurm-wlm munge) and root.
set -eu
dir=${TINYNAV_SLURM_DIR:-/tmp/tinynav-slurm}
conf=$dir/slurm.conf
stop_daemons() {
  for p in slurmd slurmctld; do
    if [ -f "$dir/$p.pid" ]; then
      pid=$(cat "$dir/$p.pid")
      kill "$pid" 2> /dev/null || true
      i=0
      while kill -0 "$pid" 2> /dev/null && [ $i -lt 30 ]; do i=$((i + 1)); sleep 0.5; done
      rm -f "$dir/$p.pid"
    fi
  done
}
case ${1:-} in
start)
  stop_daemons  # a cluster this script left running (same folder) is restarted, not doubled
  mkdir -p "$dir/ctld" "$dir/spool" "$dir/log"
  # munge: the key the package made, its run directory, the daemon as its own user.
  [ -f /etc/munge/munge.key ] || mungekey --create
  mkdir -p /run/munge && chown munge:munge /run/munge /etc/munge/munge.key
  pgrep -x munged > /dev/null || runuser -u munge -- /usr/sbin/munged
  cat > "$conf" <<CONF
ClusterName=tinynav-local
SlurmctldHost=localhost
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$dir/ctld
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$(nproc) State=UNKNOWN
PartitionName=local Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
  /usr/sbin/slurmctld -f "$conf"
  /usr/sbin/slurmd -f "$conf" -N localhost
  # Ready when the node is idle (at most 60 s).
  i=0
  until SLURM_CONF=$conf sinfo -h -N -o %T 2> /dev/null | grep -q idle; do
    i=$((i + 1))
    if [ $i -gt 60 ]; then
      echo "the local Slurm node did not come up:" >&2
      tail -n 20 "$dir/log/slurmctld.log" "$dir/log/slurmd.log" >&2 || true
      exit 1
    fi
    sleep 1
  done
  echo "local Slurm cluster up: export SLURM_CONF=$conf" ;;
stop)
  stop_daemons
  pkill -x munged 2> /dev/null || true
  echo "local Slurm cluster stopped" ;;
*)
  echo "usage: $0 start|stop" >&2; exit 2 ;;
esac
