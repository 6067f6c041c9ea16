#!/bin/bash
# One array task = shard K of N of every scene of a planned library (undique library plan):
#   undique library render LIB --shard K/N -t CPUS
# library-merge.sbatch merges them into LIB/cache afterwards.
# Usually submitted by tools/slurm/submit.sh; by hand:
#   LIB=$PWD/lib sbatch --array=0-7 --export=ALL,LIB tools/slurm/library-shards.sbatch
# Environment:
#   LIB      (required) the library directory; on a file system every node sees
#   UNDIQUE  the undique binary (default: `undique` on PATH)
# Threads: --cpus-per-task (SLURM_CPUS_PER_TASK), 1 without it.
#SBATCH --job-name=undique-library
#SBATCH --cpus-per-task=1
set -euo pipefail

fail() { echo "library-shards.sbatch: $*" >&2; exit 2; }

UNDIQUE=${UNDIQUE:-undique}
[ -n "${LIB:-}" ] || fail "LIB is not set (the library directory; pass it with sbatch --export=ALL,LIB=DIR)"
[ -n "${SLURM_ARRAY_TASK_ID:-}" ] && [ -n "${SLURM_ARRAY_TASK_COUNT:-}" ] \
  || fail "not an array task: submit with sbatch --array=0-\$((N-1)) for N shards"
[ "${SLURM_ARRAY_TASK_MIN:-0}" = 0 ] && [ "${SLURM_ARRAY_TASK_MAX:-}" = $((SLURM_ARRAY_TASK_COUNT - 1)) ] \
  || fail "the array must be 0-\$((N-1)) with step 1 (got min ${SLURM_ARRAY_TASK_MIN:-?}, max ${SLURM_ARRAY_TASK_MAX:-?}, count $SLURM_ARRAY_TASK_COUNT)"
[ -d "$LIB" ] || fail "library directory $LIB not found on $(hostname) (run undique library plan first)"
command -v "$UNDIQUE" >/dev/null || fail "undique binary \`$UNDIQUE\` not found on $(hostname) (set UNDIQUE=/path/to/undique)"

SHARD="$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT"
echo "library-shards: shard $SHARD of $LIB on $(hostname), ${SLURM_CPUS_PER_TASK:-1} thread(s)"
exec "$UNDIQUE" library render "$LIB" --shard "$SHARD" -t "${SLURM_CPUS_PER_TASK:-1}"
