# A scene library rendered as a Kubernetes Indexed Job: pod K runs shard K
# of every scene of the library (`undique library render LIB --shard K/N`);
# afterwards one pod runs `undique library merge LIB`, which writes the
# scene cache that `undique serve --library LIB` loads. Plan the library
# first, onto the shared volume: `undique library plan sweep.toml --out /data/lib`.
apiVersion: batch/v1
kind: Job
metadata:
  name: undique-library
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.org/undique:latest
          env:
            - { name: LIB, value: /data/lib }
            - { name: THREADS, value: "4" }
            - { name: SHARDS, value: "16" }
          command: ["sh", "-c"]
          args: ['exec undique library render "$LIB" --threads "$THREADS" --shard "$JOB_COMPLETION_INDEX/$SHARDS"']
          resources:
            requests: { cpu: "4", memory: 1Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: undique-data }
---
apiVersion: batch/v1
kind: Job
metadata:
  name: undique-library-merge
spec:
  backoffLimit: 0
  # Suspended until the render job is complete: `kubectl patch job
  # undique-library-merge -p '{"spec":{"suspend":false}}'` (submit.sh does it).
  suspend: true
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.org/undique:latest
          env:
            - { name: LIB, value: /data/lib }
          command: ["sh", "-c"]
          args: ['exec undique library merge "$LIB"']
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: undique-data }
