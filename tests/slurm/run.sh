#!/bin/bash
# tests/slurm/run.sh [UNDIQUE]: tools/slurm/ against a real one-node Slurm on this machine.
# Installs Slurm and MUNGE (apt), writes a private config into a temp dir, starts munged,
# slurmctld and slurmd there (stopped again on exit, whatever happens), then:
#   - a render in 3 shards (job array + merge job, tools/slurm/submit.sh) equals the one-process
#     render byte for byte (summary.json less wall_s, photons_per_s and peak_rss_bytes);
#   - a 2-scene library in 2 shards: LIB/cache holds both scenes, byte for byte what an unsharded
#     `library render` + `library merge` gives;
#   - a failing shard cancels the merge job (--kill-on-invalid-dep) instead of leaving it pending;
#   - submit.sh refuses bad arguments before submitting anything.
# UNDIQUE: the built binary (default target/release/undique of this repo). Root, or passwordless
# sudo. Prints "PASS ..."/"FAIL ..." per check and last "slurm: N passed, N failed"; exits 1 on
# any failure (printing the daemons' and jobs' logs). UNDIQUE_SLURM_KEEP=1 keeps the temp dir.
set -uo pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
UQ=${1:-$ROOT/target/release/undique}
case "$UQ" in /*) ;; *) UQ=$PWD/$UQ ;; esac
SUBMIT=$ROOT/tools/slurm/submit.sh
JOB_TIMEOUT=${UNDIQUE_SLURM_TIMEOUT:-300}   # seconds for each submitted pair of jobs
t0=$(date +%s)
PASSED=0; FAILED=0

log() { echo "slurm-test: $*"; }
pass() { PASSED=$((PASSED + 1)); echo "PASS $* [+$(( $(date +%s) - t0 )) s]"; }
fail() { FAILED=$((FAILED + 1)); echo "FAIL $* [+$(( $(date +%s) - t0 )) s]"; }
die() { echo "slurm-test: $*" >&2; FAILED=$((FAILED + 1)); exit 1; }

[ -x "$UQ" ] || { echo "slurm-test: no undique binary at $UQ (cargo build --release first, or pass its path)" >&2; exit 2; }
SUDO=; [ "$(id -u)" = 0 ] || SUDO=sudo

# ---------------------------------------------------------------- install
PKGS="slurmctld slurmd slurm-client munge"
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $PKGS >/dev/null \
  || { $SUDO apt-get update -q >/dev/null && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
       --no-install-recommends $PKGS >/dev/null; } \
  || { echo "slurm-test: installing $PKGS failed" >&2; exit 1; }
for b in munged mungekey slurmctld slurmd sbatch scontrol sinfo scancel; do
  command -v "$b" >/dev/null || PATH=$PATH:/usr/sbin:/sbin
  command -v "$b" >/dev/null || { echo "slurm-test: $b missing after the install" >&2; exit 1; }
done
log "$(slurmctld -V), $(munged --version 2>&1 | head -1)"

# ---------------------------------------------------------------- private cluster in a temp dir
# munged wants every directory above its socket to be searchable by all (0755, not mktemp's 0700)
T=$(mktemp -d /tmp/undique-slurm.XXXXXX); chmod 755 "$T"
W=$T/work; mkdir -p "$W" "$T/state" "$T/spool"
export SLURM_CONF=$T/slurm.conf
PIDS=()

show_logs() {
  local f
  for f in "$T"/munged.log "$T"/slurmctld.log "$T"/slurmd.log; do
    [ -s "$f" ] && { echo "---- $f (last 40 lines)"; tail -n 40 "$f"; }
  done
  # what a daemon said before its log file was open (the same lines again after that)
  for f in slurmctld slurmd; do
    [ -s "$T/$f.log" ] || [ ! -s "$T/$f.out" ] || { echo "---- $T/$f.out"; tail -n 40 "$T/$f.out"; }
  done
  for f in $(find "$W" -path '*/logs/*.out' 2>/dev/null); do echo "---- $f"; tail -n 20 "$f"; done
}
# our_procs: pids of what is left of this cluster (slurmstepd, job processes): every process
# started with SLURM_CONF=$SLURM_CONF in its environment (the daemons, the jobs), less this script
our_procs() {
  $SUDO env -u SLURM_CONF python3 - "SLURM_CONF=$SLURM_CONF" "$$" <<'EOF'
import os, sys
want, me = sys.argv[1].encode(), {sys.argv[2], str(os.getpid()), str(os.getppid())}
for p in filter(str.isdigit, os.listdir("/proc")):
    try:
        if p not in me and want in open(f"/proc/{p}/environ", "rb").read().split(b"\0"):
            print(p)
    except OSError:
        pass
EOF
}
# stop_pids PID...: TERM, up to 10 s for them to end, then KILL
stop_pids() {
  [ $# -gt 0 ] || return 0
  local pid alive
  for pid in "$@"; do $SUDO kill -TERM "$pid" 2>/dev/null; done
  for _ in $(seq 50); do
    alive=; for pid in "$@"; do $SUDO kill -0 "$pid" 2>/dev/null && alive=1; done
    [ -z "$alive" ] && return 0; sleep 0.2
  done
  for pid in "$@"; do $SUDO kill -KILL "$pid" 2>/dev/null; done
}
cleanup() {
  local rc=$? ids
  trap - EXIT INT TERM
  [ "$FAILED" -gt 0 ] && show_logs
  if [ -S "$T/munge.socket" ] && [ -f "$SLURM_CONF" ] && [ ${#PIDS[@]} -gt 0 ]; then
    # leave no job behind: cancel, and give the jobs up to 10 s to end
    ids=$(squeue -h -o %A 2>/dev/null)
    if [ -n "$ids" ]; then
      scancel $ids 2>/dev/null
      for _ in $(seq 20); do [ -z "$(squeue -h -o %A 2>/dev/null)" ] && break; sleep 0.5; done
    fi
  fi
  stop_pids "${PIDS[@]}"            # slurmd, slurmctld
  stop_pids $(our_procs)            # a slurmstepd or job process that outlived them
  [ -f "$T/munged.pid" ] && stop_pids "$(cat "$T/munged.pid")"
  if [ "${UNDIQUE_SLURM_KEEP:-}" = 1 ]; then log "kept $T"
  else $SUDO rm -rf "$T" 2>/dev/null || { sleep 1; $SUDO rm -rf "$T"; }
  fi
  echo "slurm tests took $(( $(date +%s) - t0 )) s"
  echo "slurm: $PASSED passed, $FAILED failed"
  [ "$FAILED" = 0 ] && [ "$rc" = 0 ] && exit 0
  exit 1
}
trap cleanup EXIT
trap 'echo "slurm-test: interrupted" >&2; FAILED=$((FAILED + 1)); exit 1' INT TERM

# munge: a key and a daemon of our own (its own socket), whatever the system's munged does
$SUDO mungekey --create --keyfile="$T/munge.key" 2>/dev/null \
  || $SUDO sh -c "umask 077; dd if=/dev/urandom of='$T/munge.key' bs=1024 count=1 2>/dev/null" \
  || die "cannot create a munge key"
$SUDO chmod 600 "$T/munge.key"
$SUDO munged --socket="$T/munge.socket" --key-file="$T/munge.key" --pid-file="$T/munged.pid" \
  --log-file="$T/munged.log" --seed-file="$T/munged.seed" || die "munged did not start"
munge -S "$T/munge.socket" -n | unmunge -S "$T/munge.socket" >/dev/null || die "munge/unmunge through $T/munge.socket failed"

# two free TCP ports (a Slurm of the system or of an earlier run may hold 6817/6818)
read -r CTLD_PORT SLURMD_PORT < <(python3 -c '
import socket
s = [socket.socket() for _ in range(2)]
for x in s: x.bind(("127.0.0.1", 0))
print(*[x.getsockname()[1] for x in s])')
HOST=$(hostname -s)
# the node as slurmd sees it (CPUs, sockets, cores, threads), less the memory (RealMemory above
# what slurmd finds at registration would drain the node) and the uptime
NODE_HW=$(slurmd -C | head -1 | sed -E 's/^NodeName=[^ ]+ //; s/ ?RealMemory=[0-9]+//')
[ -n "$NODE_HW" ] || NODE_HW="CPUs=$(nproc)"
cat > "$SLURM_CONF" <<EOF
# written by tests/slurm/run.sh: one node, no cgroups, no accounting, everything under $T
ClusterName=undiquetest
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$T/munge.socket
StateSaveLocation=$T/state
SlurmdSpoolDir=$T/spool
SlurmctldPidFile=$T/slurmctld.pid
SlurmdPidFile=$T/slurmd.pid
SlurmctldLogFile=$T/slurmctld.log
SlurmdLogFile=$T/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
MailProg=/bin/true
MinJobAge=600
NodeName=$HOST NodeAddr=127.0.0.1 $NODE_HW State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
$SUDO chmod 644 "$SLURM_CONF"

$SUDO env SLURM_CONF="$SLURM_CONF" slurmctld -D -i -f "$SLURM_CONF" >"$T/slurmctld.out" 2>&1 &
PIDS=("$!" "${PIDS[@]}")
$SUDO env SLURM_CONF="$SLURM_CONF" slurmd -D -N "$HOST" -f "$SLURM_CONF" >"$T/slurmd.out" 2>&1 &
PIDS=("$!" "${PIDS[@]}")   # slurmd first when stopping

state=
for _ in $(seq 60); do
  state=$(sinfo -h -N -n "$HOST" -o %T 2>/dev/null | head -1)
  [ "$state" = idle ] && break
  for pid in "${PIDS[@]}"; do $SUDO kill -0 "$pid" 2>/dev/null || die "a Slurm daemon exited at start (pid $pid)"; done
  sleep 1
done
[ "$state" = idle ] || die "node $HOST not idle after 60 s (sinfo says '${state:-nothing}')"
log "Slurm up in $(( $(date +%s) - t0 )) s: node $HOST idle ($NODE_HW), ports $CTLD_PORT/$SLURMD_PORT"

# ---------------------------------------------------------------- helpers
TERMINAL='COMPLETED|FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY|PREEMPTED|BOOT_FAIL|DEADLINE|SPECIAL_EXIT'
# job_states ID: the states of a job (one per array task), space-separated
job_states() {
  scontrol -o show job "$1" 2>/dev/null | grep -oE 'JobState=[A-Z_]+' | cut -d= -f2 | paste -sd' '
}
# wait_job ID SECONDS: waits until every task of job ID ended; prints the states
wait_job() {
  local id=$1 deadline=$(( $(date +%s) + $2 )) s st ended
  while :; do
    s=$(job_states "$id")
    if [ -n "$s" ]; then
      ended=1; for st in $s; do [[ $st =~ ^($TERMINAL)$ ]] || ended=; done
      [ -n "$ended" ] && { echo "$s"; return 0; }
    fi
    [ "$(date +%s)" -ge "$deadline" ] && { echo "TIMEOUT-WAITING ${s:-no-job-record}"; return 1; }
    sleep 1
  done
}
all_completed() { [ -n "$1" ] && ! tr ' ' '\n' <<<"$1" | grep -v '^$' | grep -qv '^COMPLETED$'; }
# job_id WORD OUTPUT: the id in submit.sh's line "WORD job ID: ..."
job_id() { sed -nE "s/^$1 job ([0-9]+):.*/\1/p" <<<"$2" | head -1; }

cd "$W"

# ---------------------------------------------------------------- 1. submit.sh refuses bad arguments
bad_ok=1; bad_why=
check_refused() {   # check_refused EXPECTED ARGS...
  local want=$1; shift; local out
  out=$("$SUBMIT" "$@" 2>&1) && { bad_ok=; bad_why+=" [$* accepted]"; return; }
  grep -qF -- "$want" <<<"$out" || { bad_ok=; bad_why+=" [$*: no '$want' in: $out]"; }
}
check_refused "not found" render nowhere.toml 1000 2 never
check_refused "positive whole number" render "" 1000 x never
check_refused "at least 1" render "" 1000 0 never
check_refused "not a planned library" library "$W/nolib" 2
check_refused "usage:" render
[ -z "$(squeue -h -o %A)" ] || { bad_ok=; bad_why+=" [a job was submitted]"; }
[ -n "$bad_ok" ] && pass "submit.sh refuses bad arguments before submitting" || fail "submit.sh bad arguments:$bad_why"

# ---------------------------------------------------------------- 2. a render in 3 shards = one process
if "$UQ" render -n 20000 --seed 5 -t 1 -o "$W/one" >"$W/one.log" 2>&1; then
  pass "one-process render (20000 photons, seed 5)"
else
  fail "one-process render: $(tail -n 5 "$W/one.log")"
fi
out=$(UNDIQUE="$UQ" "$SUBMIT" render "" 20000 3 "$W/sharded" 5 2>&1); rc=$?
echo "$out" | sed 's/^/  submit: /'
array=$(job_id array "$out"); merge=$(job_id merge "$out")
if [ $rc != 0 ] || [ -z "$array" ] || [ -z "$merge" ]; then
  fail "submit.sh render (exit $rc): $out"
else
  m=$(wait_job "$merge" "$JOB_TIMEOUT"); a=$(job_states "$array")
  if all_completed "$m" && all_completed "$a" && [ "$(wc -w <<<"$a")" = 3 ]; then
    pass "render array ($array: $a) and merge ($merge: $m) completed"
    diffs=
    for f in cube.npy image.png waveform.csv cube.json; do
      cmp -s "$W/one/$f" "$W/sharded/$f" || diffs+=" $f"
    done
    python3 - "$W/one/summary.json" "$W/sharded/summary.json" <<'EOF' || diffs+=" summary.json"
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
for d in (a, b):
    d.pop("wall_s"); d.pop("photons_per_s"); d.pop("peak_rss_bytes")
if a != b:
    print("summary.json differs:", {k: (a.get(k), b.get(k)) for k in set(a) | set(b) if a.get(k) != b.get(k)})
    sys.exit(1)
EOF
    [ -z "$diffs" ] && pass "3 Slurm shards merged = one process, byte for byte (cube.npy image.png waveform.csv cube.json summary.json)" \
      || fail "sharded render differs from one process in:$diffs"
  else
    fail "render jobs did not complete: array $array: ${a:-?}, merge $merge: ${m:-?}"
  fi
fi

# ---------------------------------------------------------------- 3. a library in 2 shards
cp "$ROOT/tests/library/base.toml" "$W/base.toml"
cat > "$W/sweep.toml" <<'EOF'
base = "base.toml"
photons = 9000
seed = 4
[[sweep]]
key = "cloud.0.optical_depth"
values = [0.5, 2.0]
EOF
if "$UQ" library plan "$W/sweep.toml" -o "$W/lib" >"$W/plan.log" 2>&1 \
   && "$UQ" library plan "$W/sweep.toml" -o "$W/lib1" >>"$W/plan.log" 2>&1 \
   && "$UQ" library render "$W/lib1" -t 1 >>"$W/plan.log" 2>&1 \
   && "$UQ" library merge "$W/lib1" >>"$W/plan.log" 2>&1; then
  out=$(UNDIQUE="$UQ" "$SUBMIT" library "$W/lib" 2 2>&1); rc=$?
  echo "$out" | sed 's/^/  submit: /'
  array=$(job_id array "$out"); merge=$(job_id merge "$out")
  if [ $rc != 0 ] || [ -z "$array" ] || [ -z "$merge" ]; then
    fail "submit.sh library (exit $rc): $out"
  else
    m=$(wait_job "$merge" "$JOB_TIMEOUT"); a=$(job_states "$array")
    n=$(find "$W/lib/cache" -maxdepth 1 -name '*.undqcube' 2>/dev/null | wc -l)
    if all_completed "$m" && all_completed "$a" && [ "$n" = 2 ]; then
      pass "library array ($array: $a) and merge ($merge: $m) completed: 2 scenes in lib/cache"
      # byte for byte but for the render's wall time (an f64 in the header) and so the CRC
      diffs=$(python3 - "$W/lib1/cache" "$W/lib/cache" <<'EOF'
import os, struct, sys
def masked(path):
    b = bytearray(open(path, "rb").read())
    assert b[:8] == b"UNDQCUBE", path
    at = 12                                   # magic, u32 version
    def skip_str():
        nonlocal at
        n, = struct.unpack_from("<Q", b, at); at += 8 + n
    skip_str(); skip_str(); at += 16          # crate version; key str, u64 photons, u64 seed
    skip_str(); skip_str(); at += 32          # scene name, hash; seed, photons, interactions, scatterings
    skip_str()                                # mode; then f64 wall_s
    b[at:at + 8] = bytes(8); b[-8:] = bytes(8)
    return bytes(b)
one, shards = sys.argv[1:3]
names = sorted(f for f in os.listdir(one) if f.endswith(".undqcube"))
if len(names) != 2 or names != sorted(f for f in os.listdir(shards) if f.endswith(".undqcube")):
    print(" file names:", names, sorted(os.listdir(shards)))
for f in names:
    if masked(os.path.join(one, f)) != masked(os.path.join(shards, f)):
        print("", f)
EOF
)
      [ -z "$diffs" ] && pass "library cache from 2 Slurm shards = unsharded library render, byte for byte (less wall time and CRC)" \
        || fail "library cache differs from the unsharded one:$diffs"
    else
      fail "library jobs: array $array: ${a:-?}, merge $merge: ${m:-?}, $n .undqcube file(s) in lib/cache"
    fi
  fi
else
  fail "library plan / unsharded library render: $(tail -n 5 "$W/plan.log")"
fi

# ---------------------------------------------------------------- 4. a failing shard cancels the merge
out=$(UNDIQUE=/bin/false "$SUBMIT" render "" 1000 2 "$W/failing" 2>&1); rc=$?
array=$(job_id array "$out"); merge=$(job_id merge "$out")
if [ $rc != 0 ] || [ -z "$array" ] || [ -z "$merge" ]; then
  fail "submit.sh render with a failing binary (exit $rc): $out"
else
  m=$(wait_job "$merge" 60); a=$(job_states "$array")
  if [ "$(echo $m)" = CANCELLED ] && tr ' ' '\n' <<<"$a" | grep -q '^FAILED$' && [ ! -e "$W/failing/cube.npy" ]; then
    pass "a failing shard (array $array: $a) cancels the merge ($merge: $m), no output"
  else
    fail "failing shard: array $array: ${a:-?}, merge $merge: ${m:-?} (want FAILED shards, CANCELLED merge)"
  fi
fi
