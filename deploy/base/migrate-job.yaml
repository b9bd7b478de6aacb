# Brings the schema up to date before the services start (they also migrate on start-up;
# running it once here keeps concurrent pods from racing on the first deploy).
apiVersion: batch/v1
kind: Job
metadata:
  name: nirf-migrate
spec:
  backoffLimit: 4
  template:
    metadata:
      labels:
        app.kubernetes.io/name: nirf-migrate
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: migrate
          image: nirf
          command: ["nirf", "migrate"]
          envFrom:
            - secretRef:
                name: nirf-secrets
