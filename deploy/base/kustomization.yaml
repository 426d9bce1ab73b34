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
# The bearer token every service requires. Replace it (or generate the secret elsewhere)
# before deploying anywhere shared.
secretGenerator:
  - name: neonav-token
    literals:
      - token=change-me
