apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: neonav
resources:
  - namespace.yaml
  - configmap.yaml
  - learner.yaml
  - workers.yaml
  - evaluator.yaml
images:
  - name: neonav
    newName: neonav
    newTag: latest
# No Secret is generated here: a default token would be a shared one. Create
# `neonav-tokens` before the first apply (deploy/README.md, "Launch"): its `token` (every
# call) reaches only the learner, `worker-token` the workers, `client-token` the evaluator.
