#!/usr/bin/env bash
# The Kubernetes manifests of tools/k8s, run without a cluster by
# tools/k8s/local_indexed_job.py (each Indexed Job pod in turn, with its
# JOB_COMPLETION_INDEX): the render job's shards merged by the merge job
# equal a one-process render byte for byte, and the library job fills the
# scene cache. Called by .ci/run; needs python3 with PyYAML (Debian: python3-yaml).
#   bash tests/k8s/run.sh [path/to/undique]
set -euo pipefail
cd "$(dirname "$0")/../.."
undique=$(realpath "${1:-target/release/undique}")
data=$(mktemp -d)
trap 'rm -rf "$data"' EXIT
passed=0
mkdir -p "$data/scenes"
cp scenes/default.toml "$data/scenes/fog.toml"

python3 tools/k8s/local_indexed_job.py tools/k8s/render-job.yaml tools/k8s/merge-job.yaml \
  --data "$data" --undique "$undique" --env PHOTONS=20000 --env THREADS=1 > "$data/log" 2>&1 \
  || { cat "$data/log"; exit 1; }
"$undique" render "$data/scenes/fog.toml" -n 20000 --seed 1 -t 1 -o "$data/one" > /dev/null 2>&1
python3 - "$data/one" "$data/out/fog" <<'PY'
import json, sys
a, b = sys.argv[1], sys.argv[2]
for f in ["cube.npy", "image.png", "waveform.csv", "cube.json"]:
    if open(f"{a}/{f}", "rb").read() != open(f"{b}/{f}", "rb").read():
        sys.exit(f"k8s render job: {f} differs from the one-process render")
def summary(d):
    s = json.load(open(f"{d}/summary.json"))
    for k in ("wall_s", "photons_per_s", "peak_rss_bytes"):
        s.pop(k)
    return s
if summary(a) != summary(b):
    sys.exit("k8s render job: summary.json differs from the one-process render")
PY
echo "k8s render job: 8 indexed pods + merge = the one-process render, byte for byte"
passed=$((passed + 1))

# The library job: plan onto the "volume", 16 indexed pods, then the merge.
cp tests/library/base.toml "$data/base.toml"
printf 'base = "base.toml"\nphotons = 9000\n[[sweep]]\nkey = "cloud.0.optical_depth"\nvalues = [0.5, 2.0]\n' > "$data/sweep.toml"
"$undique" library plan "$data/sweep.toml" --out "$data/lib" > /dev/null
python3 tools/k8s/local_indexed_job.py tools/k8s/library-job.yaml \
  --data "$data" --undique "$undique" --env THREADS=1 > "$data/log" 2>&1 || { cat "$data/log"; exit 1; }
cubes=$(ls "$data/lib/cache"/*.undqcube | wc -l)
[ "$cubes" = 2 ] || { echo "k8s library job: $cubes cache files, 2 expected" >&2; cat "$data/log"; exit 1; }
echo "k8s library job: 16 indexed pods + merge filled the scene cache (2 scenes)"
passed=$((passed + 1))

# A manifest whose SHARDS disagrees with its completions is caught before any pod runs.
sed 's/value: "8" }/value: "7" }/' tools/k8s/render-job.yaml > "$data/bad.yaml"
if python3 tools/k8s/local_indexed_job.py "$data/bad.yaml" --data "$data" --undique "$undique" > "$data/log" 2>&1 \
   || ! grep -q "SHARDS=7 but completions=8" "$data/log"; then
  echo "k8s: a SHARDS/completions mismatch was not caught" >&2; cat "$data/log"; exit 1
fi
passed=$((passed + 1))
echo "k8s tests: $passed passed, 0 failed"
