#!/bin/bash
# Submits an undique render or scene library to Slurm as a job array of shards plus a merge job
# that runs after every shard succeeded (--dependency=afterok). Only `undique render --shard`,
# `undique merge`, `undique library render --shard` and `undique library merge` are run.
#
#   tools/slurm/submit.sh render SCENE PHOTONS SHARDS OUT [SEED]
#       SCENE: a scene file, or "" (or -) for undique's embedded default scene; SEED default 1.
#       Shards write OUT/parts/partial-K-of-N.undqpart, the merge writes cube.npy, image.png,
#       waveform.csv, cube.json and summary.json into OUT.
#   tools/slurm/submit.sh library LIB SHARDS
#       LIB: a library planned with `undique library plan SWEEP.toml -o LIB`; the merge writes
#       LIB/cache/*.undqcube.
#
# Environment: UNDIQUE (the binary; default `undique` on PATH of the nodes), CPUS_PER_TASK
# (threads of each shard, default 1); Slurm's own SBATCH_PARTITION, SBATCH_ACCOUNT,
# SBATCH_TIMELIMIT, ... apply to both jobs. Job logs go to OUT/logs (LIB/logs).
# Prints the two job ids ("array job ID ..." and "merge job ID ..."), then where the output goes.
set -euo pipefail

HERE=$(cd "$(dirname "$0")" && pwd)
ME=$(basename "$0")
usage() {
  cat >&2 <<USAGE
usage: $ME render SCENE PHOTONS SHARDS OUT [SEED]   (SCENE "" or - : the embedded default scene)
       $ME library LIB SHARDS
USAGE
  exit 2
}
fail() { echo "$ME: $*" >&2; exit 2; }
abspath() { case "$1" in /*) printf '%s\n' "$1" ;; *) printf '%s\n' "$PWD/$1" ;; esac; }
check_shards() {
  case "$1" in ''|*[!0-9]*) fail "SHARDS must be a positive whole number, got '$1'" ;; esac
  [ "$1" -ge 1 ] || fail "SHARDS must be at least 1, got '$1'"
}
# sbatch --parsable prints "JOBID" or "JOBID;CLUSTER"
submit() { local id; id=$(sbatch --parsable "$@") || return 1; printf '%s\n' "${id%%;*}"; }

command -v sbatch >/dev/null || fail "sbatch not found: run this on a Slurm submit host"

UNDIQUE=${UNDIQUE:-undique}
case "$UNDIQUE" in */*) UNDIQUE=$(abspath "$UNDIQUE") ;; esac
CPUS_PER_TASK=${CPUS_PER_TASK:-1}
case "$CPUS_PER_TASK" in ''|0|*[!0-9]*) fail "CPUS_PER_TASK must be a positive whole number, got '$CPUS_PER_TASK'" ;; esac
export UNDIQUE

[ $# -ge 1 ] || usage
what=$1; shift
case "$what" in
  render)
    [ $# -eq 4 ] || [ $# -eq 5 ] || usage
    SCENE=$1 PHOTONS=$2 SHARDS=$3 OUT=$4 SEED=${5:-1}
    [ "$SCENE" = - ] && SCENE=
    if [ -n "$SCENE" ]; then
      [ -f "$SCENE" ] || fail "scene file '$SCENE' not found"
      SCENE=$(abspath "$SCENE")
    fi
    [ -n "$PHOTONS" ] || fail "PHOTONS is empty"
    [ -n "$SEED" ] || fail "SEED is empty"
    check_shards "$SHARDS"
    [ -n "$OUT" ] || fail "OUT is empty"
    OUT=$(abspath "$OUT")
    PARTS=$OUT/parts
    if compgen -G "$PARTS/*.undqpart" >/dev/null; then
      fail "$PARTS already holds partial results of an earlier run: remove them or choose another OUT"
    fi
    mkdir -p "$PARTS" "$OUT/logs"
    export SCENE PHOTONS SEED PARTS OUT
    array=$(submit --array="0-$((SHARDS - 1))" --cpus-per-task="$CPUS_PER_TASK" \
      --job-name=undique-render --output="$OUT/logs/render-%A_%a.out" \
      --export=ALL,UNDIQUE,SCENE,PHOTONS,SEED,PARTS "$HERE/render-shards.sbatch") \
      || fail "submitting the shard array failed"
    merge=$(submit --dependency="afterok:$array" --kill-on-invalid-dep=yes \
      --job-name=undique-merge --output="$OUT/logs/merge-%j.out" \
      --export=ALL,UNDIQUE,PARTS,OUT "$HERE/merge.sbatch") \
      || { scancel "$array" || true; fail "submitting the merge job failed (shard array $array cancelled)"; }
    echo "array job $array: $SHARDS shards of $PHOTONS photons, seed $SEED, scene ${SCENE:-(embedded default)} -> $PARTS"
    echo "merge job $merge: undique merge after every shard succeeded (afterok:$array) -> $OUT"
    echo "output: $OUT/{cube.npy,image.png,waveform.csv,cube.json,summary.json}; logs: $OUT/logs"
    ;;
  library)
    [ $# -eq 2 ] || usage
    LIB=$1 SHARDS=$2
    [ -n "$LIB" ] || fail "LIB is empty"
    [ -f "$LIB/library.json" ] || fail "'$LIB' is not a planned library (no library.json): run undique library plan SWEEP.toml -o LIB first"
    check_shards "$SHARDS"
    LIB=$(abspath "$LIB")
    mkdir -p "$LIB/logs"
    export LIB
    array=$(submit --array="0-$((SHARDS - 1))" --cpus-per-task="$CPUS_PER_TASK" \
      --job-name=undique-library --output="$LIB/logs/library-%A_%a.out" \
      --export=ALL,UNDIQUE,LIB "$HERE/library-shards.sbatch") \
      || fail "submitting the shard array failed"
    merge=$(submit --dependency="afterok:$array" --kill-on-invalid-dep=yes \
      --job-name=undique-library-merge --output="$LIB/logs/library-merge-%j.out" \
      --export=ALL,UNDIQUE,LIB "$HERE/library-merge.sbatch") \
      || { scancel "$array" || true; fail "submitting the merge job failed (shard array $array cancelled)"; }
    echo "array job $array: $SHARDS shards of every scene of $LIB"
    echo "merge job $merge: undique library merge after every shard succeeded (afterok:$array) -> $LIB/cache"
    echo "output: $LIB/cache/*.undqcube; logs: $LIB/logs"
    ;;
  -h|--help|help) usage ;;
  *) usage ;;
esac
