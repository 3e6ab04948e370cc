#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, to run the workflow through the real slurm executor
# (tests/test_slurm.py) or to try profiles/slurm before a real cluster:
#
#   scripts/slurm_local.sh start [STATE_DIR]   prints the `export SLURM_CONF=... PATH=...` to use it
#   scripts/slurm_local.sh stop  [STATE_DIR]   cancels the jobs, stops every daemon, removes the state
#
# munged, MariaDB, slurmdbd (accounting, for sacct and sacctmgr, which the executor plugin uses),
# slurmctld and one slurmd named localhost with 2 CPUs and the machine's memory. Everything lives in
# STATE_DIR (default ${TMPDIR:-/tmp}/tritex-slurm-$USER) and runs as the calling user, root or not;
# only logs/ survives `stop`. Ports: SLURM_LOCAL_PORT (default 26817) for slurmctld, +1 slurmd,
# +2 slurmdbd, +3 MariaDB; all on 127.0.0.1. Partition and account are both called `tritex`.
# Debian packages: slurm-wlm slurmdbd munge mariadb-server (scripts/install_slurm.sh installs them).
set -euo pipefail

cmd=${1:-}
STATE=${2:-${TMPDIR:-/tmp}/tritex-slurm-$(id -un)}
PORT=${SLURM_LOCAL_PORT:-26817}
USER_NAME=$(id -un)
PATH=/usr/sbin:/usr/bin:/sbin:/bin:$PATH
export SLURM_CONF=$STATE/etc/slurm.conf

die() { echo "slurm_local.sh: $*" >&2; exit 1; }

# The Slurm client commands, wrapped in $STATE/bin.
CLIENTS="sbatch srun sacct sacctmgr scancel scontrol sinfo squeue sshare"
# The daemons in start order, each with its pid file.
DAEMONS=(munged mariadbd slurmdbd slurmctld slurmd)
pidfile() { echo "$STATE/run/$1.pid"; }

# Kill a daemon by its pid file, only if that process belongs to this state directory.
stop_daemon() {
  local file pid
  file=$(pidfile "$1")
  [ -f "$file" ] || return 0
  pid=$(cat "$file")
  if [ -n "$pid" ] && cat "/proc/$pid/cmdline" "/proc/$pid/environ" 2>/dev/null | tr '\0' '\n' | grep -qF -- "$STATE"; then
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
    kill -9 "$pid" 2>/dev/null || true
  fi
  rm -f "$file"
}

stop() {
  [ -d "$STATE" ] || return 0
  if [ -f "$SLURM_CONF" ] && [ -f "$(pidfile slurmctld)" ]; then
    timeout 20 scancel --full --user="$USER_NAME" 2>/dev/null || true
    for _ in $(seq 30); do [ -z "$(timeout 5 squeue -h -o %i 2>/dev/null)" ] && break; sleep 0.5; done
  fi
  for ((i = ${#DAEMONS[@]} - 1; i >= 0; i--)); do stop_daemon "${DAEMONS[$i]}"; done
  rm -rf "${STATE:?}"/{bin,etc,run,munge,db,ctld,spool}
}

# A command that start needs, and the Debian package that has it.
need() { command -v "$1" >/dev/null || die "$1 not found: install the Debian package $2 (scripts/install_slurm.sh installs them all)"; }

# Wait up to $1 seconds for the command after it to succeed; on timeout name the daemon's log.
wait_for() {
  local end=$((SECONDS + $1)) what=$2; shift 2
  while [ $SECONDS -lt $end ]; do timeout 5 "$@" >/dev/null 2>&1 && return 0; sleep 0.2; done
  die "$what did not come up in time; see $STATE/logs/$what.log"
}

port_busy() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

start() {
  need munged munge
  for tool in mariadbd mariadb-install-db mariadb mariadb-admin; do need "$tool" mariadb-server; done
  need slurmdbd slurmdbd
  need slurmctld slurmctld
  need slurmd slurmd
  for tool in $CLIENTS; do need "$tool" slurm-client; done
  for p in "$PORT" $((PORT + 1)) $((PORT + 2)) $((PORT + 3)); do
    port_busy "$p" && die "port $p on 127.0.0.1 is in use: set SLURM_LOCAL_PORT to a free range of 4 ports"
  done
  [ -f "$(pidfile slurmctld)" ] && die "a cluster already runs in $STATE: stop it first"
  trap 'rc=$?; [ $rc = 0 ] || stop; exit $rc' EXIT
  mkdir -p "$STATE"/{etc,run,logs,munge,db,ctld,spool}
  chmod 700 "$STATE" "$STATE/munge"
  local mem
  mem=$(awk '/^MemTotal:/ {print int($2 / 1024)}' /proc/meminfo)

  # munge: a fresh key and a private socket, named to Slurm with AuthInfo.
  dd if=/dev/urandom of="$STATE/munge/munge.key" bs=1024 count=1 status=none
  chmod 400 "$STATE/munge/munge.key"
  munged --key-file="$STATE/munge/munge.key" --socket="$STATE/munge/munge.socket" \
    --pid-file="$(pidfile munged)" --log-file="$STATE/logs/munged.log" --seed-file="$STATE/munge/seed" --force
  wait_for 10 munged test -S "$STATE/munge/munge.socket"

  # MariaDB for slurmdbd, on 127.0.0.1 only, with a password made here.
  local as_user=() dbpass
  [ "$(id -u)" = 0 ] && as_user=(--user=root)
  dbpass=$(od -An -N12 -tx1 /dev/urandom | tr -d ' \n')
  mariadb-install-db --no-defaults "${as_user[@]}" --datadir="$STATE/db" --auth-root-authentication-method=normal \
    --skip-test-db > "$STATE/logs/mariadb-install.log" 2>&1 || die "mariadb-install-db failed; see $STATE/logs/mariadb-install.log"
  mariadbd --no-defaults "${as_user[@]}" --datadir="$STATE/db" --socket="$STATE/run/mariadb.sock" \
    --port=$((PORT + 3)) --bind-address=127.0.0.1 --skip-name-resolve --pid-file="$(pidfile mariadbd)" \
    --log-error="$STATE/logs/mariadbd.log" < /dev/null > /dev/null 2>&1 &
  wait_for 30 mariadbd mariadb-admin --socket="$STATE/run/mariadb.sock" -u root ping
  mariadb --socket="$STATE/run/mariadb.sock" -u root -e \
    "CREATE USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$dbpass'; GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';"

  cat > "$STATE/etc/slurmdbd.conf" <<EOF
AuthType=auth/munge
AuthInfo=socket=$STATE/munge/munge.socket
DbdHost=localhost
DbdAddr=127.0.0.1
DbdPort=$((PORT + 2))
SlurmUser=$USER_NAME
PidFile=$(pidfile slurmdbd)
LogFile=$STATE/logs/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$((PORT + 3))
StorageUser=slurm
StoragePass=$dbpass
StorageLoc=slurm_acct_db
EOF
  chmod 600 "$STATE/etc/slurmdbd.conf"

  cat > "$SLURM_CONF" <<EOF
ClusterName=tritex
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
SlurmUser=$USER_NAME
SlurmdUser=$USER_NAME
AuthType=auth/munge
AuthInfo=socket=$STATE/munge/munge.socket
CredType=cred/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/spool
SlurmctldPidFile=$(pidfile slurmctld)
SlurmdPidFile=$(pidfile slurmd)
SlurmctldLogFile=$STATE/logs/slurmctld.log
SlurmdLogFile=$STATE/logs/slurmd.log
# No cgroups in containers: processes are tracked by their parent, resources only scheduled.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/linux
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SlurmdParameters=config_overrides
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$((PORT + 2))
# The munge socket for connections to slurmdbd (AuthInfo covers only those to slurmctld and slurmd).
AccountingStoragePass=$STATE/munge/munge.socket
AccountingStoreFlags=job_comment
MpiDefault=none
ReturnToService=2
KillWait=5
MinJobAge=300
NodeName=localhost NodeAddr=127.0.0.1 CPUs=2 RealMemory=$mem State=UNKNOWN
PartitionName=tritex Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF

  # The plugin's job step drops SLURM_CONF before it calls srun inside a job, so the client
  # commands find this cluster's configuration through wrappers on PATH instead.
  mkdir -p "$STATE/bin"
  for tool in $CLIENTS; do
    printf '#!/bin/sh\nSLURM_CONF=%s exec %s "$@"\n' "$SLURM_CONF" "$(command -v "$tool")" > "$STATE/bin/$tool"
    chmod +x "$STATE/bin/$tool"
  done

  slurmdbd
  wait_for 30 slurmdbd sacctmgr -n list cluster
  sacctmgr -i add cluster tritex > /dev/null
  sacctmgr -i add account tritex description=tritex organization=tritex > /dev/null
  sacctmgr -i add user "$USER_NAME" account=tritex defaultaccount=tritex > /dev/null
  slurmctld -f "$SLURM_CONF"
  wait_for 30 slurmctld scontrol ping
  slurmd -f "$SLURM_CONF" -N localhost
  wait_for 60 slurmd bash -c '[[ "$(sinfo -h -n localhost -o %T)" =~ ^(idle|mixed|allocated)$ ]]'
  echo "export SLURM_CONF=$SLURM_CONF PATH=$STATE/bin:\$PATH"
}

case "$cmd" in
  start) start ;;
  stop) stop ;;
  *) die "usage: $0 start|stop [STATE_DIR]" ;;
esac
