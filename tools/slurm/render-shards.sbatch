#!/bin/bash
# One array task = one shard of an undique render: task K of an array 0..N-1 runs
#   undique render [SCENE] -n PHOTONS --seed SEED --shard K/N -t CPUS -o PARTS
# and writes PARTS/partial-K-of-N.undqpart. merge.sbatch adds the N parts up afterwards.
# Usually submitted by tools/slurm/submit.sh; by hand:
#   SCENE=scene.toml PHOTONS=1e7 SEED=1 PARTS=$PWD/run/parts \
#     sbatch --array=0-7 --export=ALL,SCENE,PHOTONS,SEED,PARTS tools/slurm/render-shards.sbatch
# Environment:
#   PARTS    (required) directory for the partial results; on a file system every node sees
#   PHOTONS  (required) photons of the whole run (all shards together), e.g. 2e6
#   SCENE    scene file (TOML); empty or unset: undique's embedded default scene
#   SEED     random seed (default 1)
#   UNDIQUE  the undique binary (default: `undique` on PATH)
# Threads: --cpus-per-task (SLURM_CPUS_PER_TASK), 1 without it.
#SBATCH --job-name=undique-render
#SBATCH --cpus-per-task=1
set -euo pipefail

fail() { echo "render-shards.sbatch: $*" >&2; exit 2; }

UNDIQUE=${UNDIQUE:-undique}
SEED=${SEED:-1}
SCENE=${SCENE:-}
[ -n "${PARTS:-}" ] || fail "PARTS is not set (the directory for the partial results; pass it with sbatch --export=ALL,PARTS=DIR,...)"
[ -n "${PHOTONS:-}" ] || fail "PHOTONS is not set (photons of the whole run; pass it with sbatch --export=ALL,PHOTONS=N,...)"
[ -n "${SLURM_ARRAY_TASK_ID:-}" ] && [ -n "${SLURM_ARRAY_TASK_COUNT:-}" ] \
  || fail "not an array task: submit with sbatch --array=0-\$((N-1)) for N shards"
# The shard index is the task id: the array must be exactly 0..N-1 (a %limit is fine)
[ "${SLURM_ARRAY_TASK_MIN:-0}" = 0 ] && [ "${SLURM_ARRAY_TASK_MAX:-}" = $((SLURM_ARRAY_TASK_COUNT - 1)) ] \
  || fail "the array must be 0-\$((N-1)) with step 1 (got min ${SLURM_ARRAY_TASK_MIN:-?}, max ${SLURM_ARRAY_TASK_MAX:-?}, count $SLURM_ARRAY_TASK_COUNT)"
command -v "$UNDIQUE" >/dev/null || fail "undique binary \`$UNDIQUE\` not found on $(hostname) (set UNDIQUE=/path/to/undique)"
if [ -n "$SCENE" ]; then
  [ -f "$SCENE" ] || fail "scene file $SCENE not found on $(hostname)"
  set -- "$SCENE"
else
  set --
fi

SHARD="$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT"
echo "render-shards: shard $SHARD on $(hostname), ${SLURM_CPUS_PER_TASK:-1} thread(s), scene ${SCENE:-(embedded default)}"
mkdir -p "$PARTS"
exec "$UNDIQUE" render "$@" -n "$PHOTONS" --seed "$SEED" --shard "$SHARD" \
  -t "${SLURM_CPUS_PER_TASK:-1}" -o "$PARTS"
