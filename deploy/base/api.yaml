# The query API for operator dashboards (HTTP/JSON, bearer tokens). Stateless.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nirf-api
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: nirf-api
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-api
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: api
          image: nirf
          command: ["nirf-api", "--config", "/etc/nirf/nirf.toml", "--log-json"]
          ports:
            - name: http
              containerPort: 8080
          envFrom:
            - secretRef:
                name: nirf-secrets
          readinessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 20
          resources:
            requests:
              cpu: 250m
              memory: 128Mi
            limits:
              memory: 512Mi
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
  name: nirf-api
spec:
  selector:
    app.kubernetes.io/name: nirf-api
  ports:
    - name: http
      port: 80
      targetPort: http
