#!/usr/bin/env bash
# Runs a split render or a scene library on a Kubernetes cluster with kubectl:
#   tools/k8s/submit.sh render    # render-job.yaml, then merge-job.yaml once it completes
#   tools/k8s/submit.sh library   # library-job.yaml: the indexed render, then its merge
# Edit the manifests first (image, volume claim, env values); README.md says what to set.
set -euo pipefail
cd "$(dirname "$0")"
wait_for() { # job name: waits until complete, fails at once if it failed
  while :; do
    if kubectl wait --for=condition=complete --timeout=60s "job/$1" >/dev/null 2>&1; then return 0; fi
    if [ "$(kubectl get "job/$1" -o jsonpath='{.status.conditions[?(@.type=="Failed")].status}')" = True ]; then
      echo "job $1 failed: kubectl describe job/$1; kubectl logs job/$1" >&2; return 1
    fi
  done
}
case "${1:-}" in
  render)
    kubectl apply -f render-job.yaml
    wait_for undique-render
    kubectl apply -f merge-job.yaml
    wait_for undique-merge
    kubectl logs job/undique-merge ;;
  library)
    kubectl apply -f library-job.yaml
    wait_for undique-library
    kubectl patch job undique-library-merge -p '{"spec":{"suspend":false}}'
    wait_for undique-library-merge
    kubectl logs job/undique-library-merge ;;
  *) echo "usage: $0 render|library" >&2; exit 2 ;;
esac
