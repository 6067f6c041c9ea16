# The merge of render-job.yaml's shards: start it once that job is
# complete (`kubectl wait --for=condition=complete job/undique-render`).
# `undique merge` refuses parts that do not belong together or a missing
# shard, naming it, and writes the outputs of the whole run, bit-identical
# to one process.
apiVersion: batch/v1
kind: Job
metadata:
  name: undique-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.org/undique:latest
          env:
            - { name: PARTS, value: /data/parts/fog }
            - { name: OUT, value: /data/out/fog }
          command: ["sh", "-c"]
          args: ['exec undique merge "$PARTS" --out "$OUT"']
          resources:
            requests: { cpu: "1", memory: 1Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: undique-data }
