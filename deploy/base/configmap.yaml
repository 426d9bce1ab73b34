# One place for the run's settings; the containers read them as environment variables
# and pass them on as arguments.
apiVersion: v1
kind: ConfigMap
metadata:
  name: neonav-config
data:
  PRESET: small
  VARIANT: ours
  LOSS: reference
  # Training updates before the learner stops training (it keeps serving).
  STEPS: "100000"
  CHECKPOINT_SECS: "300"
  KEEP_CHECKPOINTS: "5"
  REPLAY_MB: "2048"
  EXPERT_MIX: "0"
  WORKER_THREADS: "2"
  EVAL_TASKS: "500"
  # The benchmark every pod generates for itself (deterministic for a seed).
  DATA_SEED: "0"
