# Train workers: each claims one train job at a time and fits the scan's field (minutes on
# CPU; set worker.train.device = "cuda" with an image built with the cuda feature and a GPU
# request to train on GPUs). KEDA scales this pool on the train queue's depth (keda.yaml).
# On SIGTERM a worker finishes the job it holds, then exits; the grace period covers one
# job, and a worker killed past it loses only its lease (the job is retried elsewhere).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nirf-worker-train
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: nirf-worker-train
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-worker-train
    spec:
      terminationGracePeriodSeconds: 900
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: worker
          image: nirf
          command: ["nirf-worker", "--config", "/etc/nirf/nirf.toml"]
          env:
            - name: NIRF__WORKER__STAGES
              value: '["train"]'
            - name: RUST_LOG
              value: info
          envFrom:
            - secretRef:
                name: nirf-secrets
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: config
              mountPath: /etc/nirf
              readOnly: true
            - name: work
              mountPath: /var/lib/nirf/work
      volumes:
        - name: config
          configMap:
            name: nirf-config
        - name: work
          emptyDir:
            sizeLimit: 4Gi
