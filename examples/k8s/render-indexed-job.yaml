# Render a large dataset as a Kubernetes Indexed Job: 16 pods, one shard each, on a shared volume.
#   kubectl apply -f examples/k8s/render-indexed-job.yaml
# then, once the Job has completed, from any pod or machine that mounts the volume:
#   scenegen merge /data/big
apiVersion: batch/v1
kind: Job
metadata:
  name: scenegen-render
spec:
  completionMode: Indexed   # each pod gets JOB_COMPLETION_INDEX = 0..completions-1
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 3   # a failed shard is retried on its own; a retry resumes its finished scenes
  maxFailedIndexes: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: render
          image: registry.example.org/darnn-toolkit:latest   # an image with `make install` done
          command: ["/app/.venv/bin/scenegen", "render", "--scenes", "1000", "--frames", "100",
                    "--out", "/data/big", "--seed", "0", "--workers", "8",
                    "--shard", "auto", "--shard-count", "16", "--no-progress"]
          resources:
            requests: {cpu: "8", memory: 16Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: scenegen-data}   # ReadWriteMany
