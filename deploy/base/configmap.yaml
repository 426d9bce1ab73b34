# One place for the run's settings; the containers read them as environment variables
# and pass them on as arguments.
apiVersion: v1
kind: ConfigMap
metadata:
  name: neonav-config
data:
  # Training updates before the learner stops training (it keeps serving).
  STEPS: "100000"
  CHECKPOINT_SECS: "300"
  KEEP_CHECKPOINTS: "5"
  REPLAY_MB: "2048"
  WORKER_THREADS: "2"
  EVAL_TASKS: "500"
  # The benchmark every pod generates for itself (deterministic for a seed).
  DATA_SEED: "0"
---
# The training recipe (`--recipe`), one file for the learner and every worker, so that
# they cannot disagree on what is trained. Fields left out keep their defaults; see
# docs/cli.md. recipes/transfer.json in the repository is the shipped model's.
apiVersion: v1
kind: ConfigMap
metadata:
  name: neonav-recipe
data:
  recipe.json: |
    {
      "preset": "small",
      "variant": "ours",
      "loss": "reference",
      "rollout": {"expert_mix": 0.0}
    }
