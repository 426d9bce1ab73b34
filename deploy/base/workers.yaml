# Environment workers: scale with `kubectl -n neonav scale deployment/worker --replicas=N`.
# Each pod's name is its worker id; a worker may join or leave at any time.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker
  labels: {app: neonav, component: worker}
spec:
  replicas: 4
  selector:
    matchLabels: {app: neonav, component: worker}
  template:
    metadata:
      labels: {app: neonav, component: worker}
    spec:
      # SIGTERM: stop rolling out, deliver what is unacked for at most the drain deadline
      # (20 s), which ends well inside the grace period.
      terminationGracePeriodSeconds: 30
      initContainers:
        - name: benchmark
          image: neonav
          args: ["scenes", "generate", "--out", "/data/benchmark", "--seed", "$(DATA_SEED)", "--no-rgb", "--force"]
          envFrom: [{configMapRef: {name: neonav-config}}]
          volumeMounts: [{name: data, mountPath: /data}]
      containers:
        - name: worker
          image: neonav
          args:
            - worker
            - --learner=http://learner:50051
            - --data=/data/benchmark
            - --id=$(POD_NAME)
            - --threads=$(WORKER_THREADS)
            - --recipe=/etc/neonav/recipe.json
            - --drain-deadline-secs=20
            - --log-format=json
          envFrom: [{configMapRef: {name: neonav-config}}]
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
            # Pushes shards and reads the policy (its weights), nothing else.
            - name: NEONAV_TOKEN
              valueFrom: {secretKeyRef: {name: neonav-tokens, key: worker-token}}
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: recipe, mountPath: /etc/neonav, readOnly: true}
      volumes:
        - name: data
          emptyDir: {}
        - name: recipe
          configMap: {name: neonav-recipe}
