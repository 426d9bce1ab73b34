# The learner on a GPU: the wgpu image (see deploy/Dockerfile) and one nvidia.com/gpu.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
images:
  - name: neonav
    newName: neonav
    newTag: gpu
patches:
  - target: {kind: StatefulSet, name: learner}
    patch: |-
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --device=wgpu
      - op: add
        path: /spec/template/spec/containers/0/resources/limits/nvidia.com~1gpu
        value: 1
      - op: add
        path: /spec/template/spec/containers/0/resources/requests/nvidia.com~1gpu
        value: 1
