#!/bin/bash
# Merges every scene's shards (library-shards.sbatch) into the scene cache LIB/cache that
# `undique serve --library LIB` loads:  undique library merge LIB
# Submitted by tools/slurm/submit.sh with --dependency=afterok:<array job>; by hand:
#   LIB=$PWD/lib sbatch --dependency=afterok:JOBID --export=ALL,LIB tools/slurm/library-merge.sbatch
# Environment:
#   LIB      (required) the library directory
#   UNDIQUE  the undique binary (default: `undique` on PATH)
#SBATCH --job-name=undique-library-merge
#SBATCH --cpus-per-task=1
set -euo pipefail

fail() { echo "library-merge.sbatch: $*" >&2; exit 2; }

UNDIQUE=${UNDIQUE:-undique}
[ -n "${LIB:-}" ] || fail "LIB is not set (the library directory; pass it with sbatch --export=ALL,LIB=DIR)"
[ -d "$LIB" ] || fail "library directory $LIB not found on $(hostname)"
command -v "$UNDIQUE" >/dev/null || fail "undique binary \`$UNDIQUE\` not found on $(hostname) (set UNDIQUE=/path/to/undique)"

echo "library-merge: $LIB on $(hostname)"
exec "$UNDIQUE" library merge "$LIB"
