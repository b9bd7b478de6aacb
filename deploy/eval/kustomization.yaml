# The evaluation suite (`nirf eval`, ../../README.md) as one Kubernetes Indexed Job: each of
# its pods runs one shard of the plan into one shared volume, so the suite's fields are
# trained side by side, each once. It needs nothing of deploy/base (no database, no bucket).
# Apply with
#   kubectl apply -k deploy/eval
# and read the table from the volume when the Job completes (`table.md`, written whole by
# the last shard to finish; `nirf eval --merge --out DIR` rebuilds it from the records).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: nirf
labels:
  - pairs:
      app.kubernetes.io/part-of: nirf
    includeSelectors: false
resources:
  - results-pvc.yaml
  - eval-job.yaml
images:
  - name: nirf
    newName: nirf
    newTag: latest
