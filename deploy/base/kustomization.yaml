# NIRF at scale: ingest, the query API and two pools of queue workers on one Postgres and
# one S3 bucket, workers scaled on queue depth by KEDA. Apply with
#   kubectl apply -k deploy/base
# after creating the nirf-secrets Secret (deploy/README.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: nirf
labels:
  - pairs:
      app.kubernetes.io/part-of: nirf
    includeSelectors: false
resources:
  - namespace.yaml
  - config.yaml
  - migrate-job.yaml
  - ingest.yaml
  - api.yaml
  - worker-train.yaml
  - worker-analyse.yaml
  - keda.yaml
images:
  - name: nirf
    newName: nirf
    newTag: latest
