apiVersion: v1
kind: Service
metadata:
  name: learner
  labels: {app: neonav, component: learner}
spec:
  selector: {app: neonav, component: learner}
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: learner
  labels: {app: neonav, component: learner}
spec:
  serviceName: learner
  # One learner per run: it owns the checkpoints on its volume.
  replicas: 1
  selector:
    matchLabels: {app: neonav, component: learner}
  template:
    metadata:
      labels: {app: neonav, component: learner}
    spec:
      # SIGTERM makes the learner finish its update and write a checkpoint.
      terminationGracePeriodSeconds: 120
      initContainers:
        - name: benchmark
          image: neonav
          args: ["scenes", "generate", "--out", "/data/benchmark", "--seed", "$(DATA_SEED)", "--no-rgb", "--force"]
          envFrom: [{configMapRef: {name: neonav-config}}]
          volumeMounts: [{name: data, mountPath: /data}]
      containers:
        - name: learner
          image: neonav
          args:
            - learner
            - --listen=0.0.0.0:50051
            - --data=/data/benchmark
            - --run=/run/neonav
            - --recipe=/etc/neonav/recipe.json
            - --steps=$(STEPS)
            - --checkpoint-secs=$(CHECKPOINT_SECS)
            - --keep-checkpoints=$(KEEP_CHECKPOINTS)
            - --replay-mb=$(REPLAY_MB)
            - --log-format=json
          envFrom: [{configMapRef: {name: neonav-config}}]
          env:
            # The learner checks all three: the operator's, the workers' and the clients'.
            - name: NEONAV_TOKEN
              valueFrom: {secretKeyRef: {name: neonav-tokens, key: token}}
            - name: NEONAV_WORKER_TOKEN
              valueFrom: {secretKeyRef: {name: neonav-tokens, key: worker-token}}
            - name: NEONAV_CLIENT_TOKEN
              valueFrom: {secretKeyRef: {name: neonav-tokens, key: client-token}}
          ports:
            - {name: grpc, containerPort: 50051}
          # Native gRPC probes against grpc.health.v1 (open without the token).
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 30
            periodSeconds: 20
          resources:
            requests: {cpu: "4", memory: 8Gi}
            limits: {memory: 16Gi}
          volumeMounts:
            - {name: checkpoints, mountPath: /run/neonav}
            - {name: data, mountPath: /data}
            - {name: recipe, mountPath: /etc/neonav, readOnly: true}
      volumes:
        - name: data
          emptyDir: {}
        - name: recipe
          configMap: {name: neonav-recipe}
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}
