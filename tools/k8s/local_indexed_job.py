#!/usr/bin/env python3
"""Runs the Jobs of a Kubernetes manifest here, without a cluster, the way
the Job controller would run their pods: an Indexed Job once per index with
JOB_COMPLETION_INDEX set, any other Job once, in the order of the file.

It checks what a cluster would only show at run time: every Job has one
container whose command calls undique only through `render --shard`,
`merge`, `library render --shard` or `library merge`, and an Indexed Job's
SHARDS equals its completions. Pods run one at a time here; the volume
mounted at /data is the directory given with --data, and `undique` is the
binary given with --undique. --env NAME=VALUE overrides a container
variable (a smaller PHOTONS for a test), as a kustomize patch would.

    python3 tools/k8s/local_indexed_job.py tools/k8s/render-job.yaml \\
        tools/k8s/merge-job.yaml --data /tmp/data --undique target/release/undique \\
        --env PHOTONS=20000 --env THREADS=1
"""
import argparse
import os
import re
import shlex
import subprocess
import sys

import yaml

ALLOWED = [r"render .*--shard", r"merge ", r"library render .*--shard", r"library merge "]


def fail(msg):
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(1)


def pod_command(job, name):
    containers = job["spec"]["template"]["spec"]["containers"]
    if len(containers) != 1:
        fail(f"{name}: expected one container, found {len(containers)}")
    c = containers[0]
    argv = list(c.get("command", [])) + list(c.get("args", []))
    env = {e["name"]: str(e["value"]) for e in c.get("env", [])}
    text = " ".join(argv)
    if "undique" not in text:
        fail(f"{name}: the container does not run undique")
    calls = re.findall(r"undique ([^;&|]*)", text)
    for call in calls:
        if not any(re.match(p, call.strip() + " ") for p in ALLOWED):
            fail(f"{name}: `undique {call.strip()}` is not render --shard, merge, library render --shard or library merge")
    return argv, env


def run_pod(name, argv, env, data, undique, index=None):
    # The pod's view: /data is the volume, `undique` is on PATH.
    bindir = os.path.dirname(os.path.abspath(undique))
    full = dict(os.environ)
    full.update({k: v.replace("/data", data) for k, v in env.items()})
    full["PATH"] = bindir + os.pathsep + full.get("PATH", "")
    if index is not None:
        full["JOB_COMPLETION_INDEX"] = str(index)
    argv = [a.replace("/data", data) for a in argv]
    if os.path.basename(undique) != "undique":
        fail("--undique must name a binary called undique")
    label = f"{name}[{index}]" if index is not None else name
    print(f"pod {label}: {shlex.join(argv)}", flush=True)
    r = subprocess.run(argv, env=full)
    if r.returncode != 0:
        fail(f"pod {label} failed with exit code {r.returncode}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("manifests", nargs="+")
    ap.add_argument("--data", required=True, help="directory standing for the volume mounted at /data")
    ap.add_argument("--undique", required=True, help="the undique binary")
    ap.add_argument("--env", action="append", default=[], help="NAME=VALUE overriding a container variable")
    args = ap.parse_args()
    overrides = dict(e.split("=", 1) for e in args.env)
    data = os.path.abspath(args.data)
    for path in args.manifests:
        with open(path) as f:
            docs = [d for d in yaml.safe_load_all(f) if d]
        for job in docs:
            if job.get("kind") != "Job":
                fail(f"{path}: a {job.get('kind')} is not a Job")
            name = job["metadata"]["name"]
            argv, env = pod_command(job, name)
            env.update({k: v for k, v in overrides.items() if k in env})
            spec = job["spec"]
            if spec.get("completionMode") == "Indexed":
                n = int(spec["completions"])
                if "SHARDS" in env and int(env["SHARDS"]) != n:
                    fail(f"{name}: SHARDS={env['SHARDS']} but completions={n}: shards would be missing or refused")
                for k in range(n):
                    run_pod(name, argv, env, data, args.undique, index=k)
            else:
                run_pod(name, argv, env, data, args.undique)
    print("all pods succeeded")


if __name__ == "__main__":
    main()
