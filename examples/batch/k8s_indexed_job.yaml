# Map the recordings of a manifest as a Kubernetes Indexed Job: `completions` pods, each with its
# JOB_COMPLETION_INDEX, each mapping one shard (`sdfest map --manifest --shard I/N`); N must equal
# `completions`. The manifest and the recordings are read from, and the run folders written to, a shared
# volume. A pod that fails is retried (backoffLimitPerIndex) and skips what its shard already finished.
#
#   kubectl apply -f examples/batch/k8s_indexed_job.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: sdfest-map
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: sdfest
          image: registry.example.org/sdfest:latest
          command: ["sh", "-c"]
          args:
            - exec sdfest map --manifest /data/scans.txt --out /data/maps --shard "$JOB_COMPLETION_INDEX/4"
          resources:
            requests:
              cpu: "2"
              memory: 8Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: sdfest-data
