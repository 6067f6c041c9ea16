# One render split into SHARDS shards as a Kubernetes Indexed Job: pod K of
# the job runs `undique render --shard K/SHARDS` (K from the pod's
# JOB_COMPLETION_INDEX) and writes its partial result to a shared volume;
# merge-job.yaml then runs `undique merge` on the parts (tools/k8s/README.md).
#
# Edit before applying: the image (one with the undique binary), the
# volume claim (ReadWriteMany, shared by every pod) and the env values;
# SHARDS must equal completions (tools/k8s/local_indexed_job.py checks it).
apiVersion: batch/v1
kind: Job
metadata:
  name: undique-render
spec:
  completionMode: Indexed
  completions: 8          # the shard count N
  parallelism: 8          # pods at once
  backoffLimitPerIndex: 2 # a failed shard is retried on its own
  maxFailedIndexes: 0     # a shard that keeps failing fails the job
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.org/undique:latest
          env:
            - { name: SCENE, value: /data/scenes/fog.toml }
            - { name: PHOTONS, value: "1e9" }
            - { name: SEED, value: "1" }
            - { name: THREADS, value: "4" }
            - { name: SHARDS, value: "8" }
            - { name: PARTS, value: /data/parts/fog }
          command: ["sh", "-c"]
          args:
            - >-
              exec undique render "$SCENE" --photons "$PHOTONS" --seed "$SEED"
              --threads "$THREADS" --shard "$JOB_COMPLETION_INDEX/$SHARDS" --out "$PARTS"
          resources:
            requests: { cpu: "4", memory: 1Gi }
            limits: { cpu: "4", memory: 2Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: undique-data }
