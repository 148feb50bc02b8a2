#!/usr/bin/env bash
# A real single-node Slurm cluster on this machine, for testing deploy/slurm/ (CI uses it).
#
#   deploy/slurm/local-cluster.sh install   # Debian's slurm-wlm and munge (root)
#   deploy/slurm/local-cluster.sh start     # munged, slurmctld, slurmd; waits until idle
#   deploy/slurm/local-cluster.sh stop      # stops all three
#
# Runs as root without systemd or cgroups. It writes /etc/slurm/slurm.conf (keeping any
# existing one as slurm.conf.modbots-backup) and is meant for throwaway test machines, not for
# a real cluster: there, use the site's Slurm.
set -euo pipefail

host="$(hostname -s)"
conf=/etc/slurm/slurm.conf

install_packages() {
  if command -v sbatch >/dev/null && command -v slurmctld >/dev/null && command -v munged >/dev/null; then
    echo "slurm-wlm and munge are installed"
    return
  fi
  apt-get update -qq
  # "policy-rc.d denied execution" is expected: the daemons are started by `start`, not by apt.
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge
}

write_conf() {
  local node
  node="$(slurmd -C | head -n 1)"  # NodeName=<host> CPUs=... RealMemory=...
  [ -f "$conf" ] && [ ! -f "$conf.modbots-backup" ] && cp "$conf" "$conf.modbots-backup"
  mkdir -p /etc/slurm /run/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
  cat >"$conf" <<EOF
ClusterName=modbots-test
SlurmctldHost=${host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmctldPidFile=/run/slurm/slurmctld.pid
SlurmdPidFile=/run/slurm/slurmd.pid
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
${node} NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=debug Nodes=${host} Default=YES MaxTime=INFINITE State=UP
EOF
}

start() {
  if sinfo -h -o %T 2>/dev/null | grep -q idle; then
    echo "a Slurm node is already up"
    sinfo
    return
  fi
  install -d -o munge -g munge -m 0755 /run/munge
  if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged
  fi
  munge -n | unmunge >/dev/null
  write_conf
  /usr/sbin/slurmctld
  /usr/sbin/slurmd
  for _ in $(seq 60); do
    if sinfo -h -o %T 2>/dev/null | grep -q idle; then
      sinfo
      return
    fi
    sleep 1
  done
  echo "the local Slurm node did not become idle; see /var/log/slurm/" >&2
  sinfo >&2 || true
  exit 1
}

stop() {
  for pid_file in /run/slurm/slurmd.pid /run/slurm/slurmctld.pid; do
    [ -f "$pid_file" ] && kill "$(cat "$pid_file")" 2>/dev/null || true
  done
  pkill -x munged 2>/dev/null || true
}

case "${1:-}" in
  install) install_packages ;;
  start) start ;;
  stop) stop ;;
  *) echo "usage: $0 install|start|stop" >&2; exit 2 ;;
esac
