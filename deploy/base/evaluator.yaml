apiVersion: v1
kind: Service
metadata:
  name: evaluator
  labels: {app: neonav, component: evaluator}
spec:
  selector: {app: neonav, component: evaluator}
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: evaluator-store
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 10Gi}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: evaluator
  labels: {app: neonav, component: evaluator}
spec:
  # The results database is one SQLite file: one evaluator per store.
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app: neonav, component: evaluator}
  template:
    metadata:
      labels: {app: neonav, component: evaluator}
    spec:
      initContainers:
        - name: benchmark
          image: neonav
          args: ["scenes", "generate", "--out", "/data/benchmark", "--seed", "$(DATA_SEED)", "--no-rgb", "--force"]
          envFrom: [{configMapRef: {name: neonav-config}}]
          volumeMounts: [{name: data, mountPath: /data}]
      containers:
        - name: evaluator
          image: neonav
          args:
            - evaluator
            - --listen=0.0.0.0:50052
            - --learner=http://learner:50051
            - --data=/data/benchmark
            - --store=/store
            - --follow
            - --follow-tasks=$(EVAL_TASKS)
            - --log-format=json
          envFrom: [{configMapRef: {name: neonav-config}}]
          env:
            # Reads the learner's checkpoints, and is what its own callers must present.
            - name: NEONAV_TOKEN
              valueFrom: {secretKeyRef: {name: neonav-tokens, key: client-token}}
          ports:
            - {name: grpc, containerPort: 50052}
          readinessProbe:
            grpc: {port: 50052}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50052}
            initialDelaySeconds: 30
            periodSeconds: 20
          resources:
            requests: {cpu: "4", memory: 4Gi}
            limits: {memory: 8Gi}
          volumeMounts:
            - {name: store, mountPath: /store}
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          emptyDir: {}
        - name: store
          persistentVolumeClaim: {claimName: evaluator-store}
