# The full suite in 40 shards (`nirf eval --shard K/40`, K the pod's completion index):
# the plan's 940 distinct scans are dealt out in turn, and every row that shares a scan goes
# with it, so each field is trained by one pod. On two cores an AXON40 scan takes about a
# minute with its training (the TV's may take longer), so a shard's 23 or 24 scans take
# under an hour. A failed pod is retried with --resume: the records it wrote stay and it
# runs only the missing ones (a field it stored is read back). Change completions,
# parallelism and the N of --shard together.
apiVersion: batch/v1
kind: Job
metadata:
  name: nirf-eval
spec:
  completionMode: Indexed
  completions: 40
  parallelism: 40
  backoffLimit: 80
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-eval
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: eval
          image: nirf
          command: ["nirf"]
          args:
            - eval
            - --method
            - both
            - --shard
            - $(SHARD_INDEX)/40
            - --resume
            - --out
            - /results
          env:
            # The pod's completion index (the control plane also sets it as
            # JOB_COMPLETION_INDEX; named here so that args can expand it).
            - name: SHARD_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: RUST_LOG
              value: info
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: results
              mountPath: /results
            - name: scratch
              mountPath: /tmp
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: nirf-eval-results
        - name: scratch
          emptyDir:
            sizeLimit: 2Gi
