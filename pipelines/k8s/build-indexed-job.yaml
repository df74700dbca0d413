# openx-sound as a Kubernetes Indexed Job: pod i builds worker share i of N into a shared
# volume. Keep `completions`, `parallelism` and OXS_WORKERS equal, and no larger than the
# plan's shard count (the plan pod prints it; a pod past it has nothing to build).
# Before it, plan once (`openx-sound build --manifest /data/subset.yaml --plan-only` in a
# one-off pod on the same volume, with the pods' --provider) so the pods read the cached plan
# instead of every source record each; the plan pod, the build pods and any rerun must name
# the same provider and ONNX Runtime library (build.json records both and refuses others).
# After it completes, run the finalize Job below
# (kubectl apply -f ... ; kubectl wait --for=condition=complete job/openx-sound).
apiVersion: batch/v1
kind: Job
metadata:
  name: openx-sound
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 2        # a failed index is retried on its own and keeps its share (Kubernetes 1.29+)
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: build
          image: your-registry/openx-sound:0.1.0   # an image with the binary, target/onnxruntime and /bin/sh
          # Exit 1 means the share finished with some episodes skipped (listed in the shard
          # receipts and the report): the index is done, and a retry would only skip them again.
          command: ["/bin/sh", "-c"]
          args:
            - |
              openx-sound build --manifest /data/subset.yaml --provider cpu --jobs 2 --quiet
              rc=$?
              if [ "$rc" -eq 1 ]; then
                echo "openx-sound: worker $JOB_COMPLETION_INDEX finished with skipped episodes (see the report)"
                exit 0
              fi
              exit "$rc"
          env:
            - name: OXS_WORKERS                      # JOB_COMPLETION_INDEX is set by Kubernetes
              value: "8"
            - name: ORT_DYLIB_PATH
              value: /opt/openx-sound/onnxruntime/libonnxruntime.so.1.31.1
          # Memory: what `openx-sound plan --pack P` states for 2 workers (after `openx-sound
          # calibrate`); the build refuses a --jobs that does not fit in the pod's limit. The
          # reference pack needs under 1Gi, MMAudio small_16k 8Gi (one worker peaked at 6.3Gi with
          # the full-size pack; weights held once, shared by the workers). A CUDA pack also asks for the GPU: nvidia.com/gpu: 1.
          resources:
            requests: { cpu: "2", memory: 8Gi }
            limits: { memory: 8Gi }
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: openx-sound-data }   # ReadWriteMany
---
apiVersion: batch/v1
kind: Job
metadata:
  name: openx-sound-finalize
spec:
  backoffLimit: 1                # missing or damaged shards stay so: say it, do not retry six times
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: finalize
          image: your-registry/openx-sound:0.1.0
          # Exit 1: dataset.json and the report are written, with skipped episodes listed.
          command: ["/bin/sh", "-c"]
          args:
            - |
              openx-sound build --manifest /data/subset.yaml --finalize
              rc=$?
              [ "$rc" -le 1 ] || exit "$rc"
          volumeMounts:
            - { name: data, mountPath: /data }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: openx-sound-data }
