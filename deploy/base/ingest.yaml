# The gRPC ingest: devices upload frames here. Stateless; scale by hand or with an HPA on
# CPU. The gRPC health service answers the probes.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nirf-ingest
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: nirf-ingest
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-ingest
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: ingest
          image: nirf
          command: ["nirf-ingest", "--config", "/etc/nirf/nirf.toml", "--log-json"]
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9464
          envFrom:
            - secretRef:
                name: nirf-secrets
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 20
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              memory: 1Gi
          volumeMounts:
            - name: config
              mountPath: /etc/nirf
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: nirf-config
---
apiVersion: v1
kind: Service
metadata:
  name: nirf-ingest
spec:
  selector:
    app.kubernetes.io/name: nirf-ingest
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
