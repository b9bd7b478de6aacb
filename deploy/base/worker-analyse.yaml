# Analysis workers: the detect and mesh stages (seconds a scan, given the trained field).
# KEDA scales this pool on the detect and mesh queues' depth (keda.yaml).
# On SIGTERM a worker finishes the job it holds, then exits; the grace period covers one
# job, and a worker killed past it loses only its lease (the job is retried elsewhere).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nirf-worker-analyse
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: nirf-worker-analyse
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-worker-analyse
    spec:
      terminationGracePeriodSeconds: 120
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: worker
          image: nirf
          command: ["nirf-worker", "--config", "/etc/nirf/nirf.toml"]
          env:
            - name: NIRF__WORKER__STAGES
              value: '["detect","mesh"]'
            - name: RUST_LOG
              value: info
          envFrom:
            - secretRef:
                name: nirf-secrets
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 2Gi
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
