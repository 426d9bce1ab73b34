//! `neonav cluster local`: a learner, N workers and an evaluator as separate processes on
//! loopback, started from one recipe file so that the learner and the workers cannot
//! disagree on what is trained, and watched until the learner has written its final
//! checkpoint. Dropping the cluster stops workers first, then the evaluator, then the
//! learner (which checkpoints on SIGTERM).

use std::path::{Path, PathBuf};
use std::time::Duration;

use neonav_model::Recipe;
use neonav_proto::v1::{GetStatusRequest, LearnerStatus};

use crate::error::{ClusterError, Result};
use crate::process::{Launcher, Service};

/// How long `train` goes on asking a learner that runs but does not answer its status
/// before it gives the run up, unless the spec says otherwise: long enough for a machine
/// loaded by other work (a build, an evaluation) to answer again, short enough that a
/// frozen learner ends the run.
pub const STATUS_PATIENCE: Duration = Duration::from_secs(120);

/// What to start.
#[derive(Debug, Clone)]
pub struct LocalSpec {
    /// Dataset directory; the default benchmark is generated there when it is missing,
    /// with `train_homes` training homes (its test homes and tasks do not depend on them).
    pub data: PathBuf,
    /// Training homes of a benchmark generated into `data` (`None`: the generator's 8).
    pub train_homes: Option<usize>,
    /// Run directory: `learner/`, `evaluator/`, `logs/` and `recipe.json`.
    pub run: PathBuf,
    pub workers: usize,
    /// Training updates.
    pub steps: u64,
    /// The learner checkpoints every this many updates (`None`: every quarter of `steps`).
    pub checkpoint_every: Option<u64>,
    /// Checkpoints the learner keeps (`None`: its default), so that a run can be chosen
    /// from on validation homes afterwards.
    pub keep_checkpoints: Option<usize>,
    /// The learner's replay in MiB (`None`: its default). A smaller replay holds fresher
    /// steps: less lag between the policy that acted and the weights that train.
    pub replay_mb: Option<usize>,
    /// The learner publishes its weights to the workers every this many updates (`None`:
    /// its default). Fewer updates between snapshots, less lag; each costs a copy of
    /// every weight.
    pub policy_every: Option<u64>,
    pub recipe: Recipe,
    /// Start the learner from this checkpoint's weights (fine-tuning).
    pub init_from: Option<PathBuf>,
    /// The learner's `--device` (`None`: the CPU). Workers and the evaluator act on the
    /// CPU: one decision at a time is not worth a GPU's launch latency.
    pub learner_device: Option<String>,
    /// Every process requires (and sends) this token.
    pub token: Option<String>,
    /// How long a learner that runs may leave its status unanswered before the run is
    /// given up (`STATUS_PATIENCE` unless a caller knows its machine better).
    pub status_patience: Duration,
}

/// The running processes.
pub struct LocalCluster {
    // Field order is drop order: workers stop before the services they feed.
    workers: Vec<Service>,
    evaluator: Service,
    learner: Service,
    pub learner_url: String,
    pub evaluator_url: String,
    pub steps: u64,
    token: Option<String>,
    status_patience: Duration,
}

fn s(v: impl ToString) -> String {
    v.to_string()
}

/// The arguments that hand a child process its recipe: the one file every process reads.
fn recipe_file_args(file: &Path) -> [String; 2] {
    [s("--recipe"), s(file.display())]
}

impl LocalCluster {
    /// Generates the benchmark if `spec.data` has none, writes the recipe file, and starts
    /// the learner, the evaluator and the workers, in that order.
    pub fn start(spec: &LocalSpec) -> Result<LocalCluster> {
        if spec.workers == 0 {
            return Err(ClusterError::Invalid("--workers must be at least 1".into()));
        }
        let launcher = Launcher::current(&spec.run.join("logs"), spec.token.clone())?;
        if !spec.data.join("dataset.json").is_file() {
            tracing::info!(data = %spec.data.display(), train_homes = ?spec.train_homes, "generating the default benchmark");
            let mut generate = vec![
                s("scenes"),
                s("generate"),
                s("--out"),
                s(spec.data.display()),
            ];
            if let Some(homes) = spec.train_homes {
                generate.extend([s("--train"), s(homes)]);
            }
            launcher.run_to_end("generating the benchmark", &generate)?;
        }
        let recipe_file = spec.run.join("recipe.json");
        spec.recipe.save(&recipe_file)?;
        let data = s(spec.data.display());
        let mut learner_args = vec![
            s("learner"),
            s("--listen"),
            s("127.0.0.1:0"),
            s("--data"),
            data.clone(),
            s("--run"),
            s(spec.run.join("learner").display()),
            s("--steps"),
            s(spec.steps),
            s("--checkpoint-every"),
            s(spec.checkpoint_every.unwrap_or(spec.steps / 4).max(1)),
        ];
        if let Some(keep) = spec.keep_checkpoints {
            learner_args.extend([s("--keep-checkpoints"), s(keep)]);
        }
        if let Some(mb) = spec.replay_mb {
            learner_args.extend([s("--replay-mb"), s(mb)]);
        }
        if let Some(every) = spec.policy_every {
            learner_args.extend([s("--policy-every"), s(every)]);
        }
        learner_args.extend(recipe_file_args(&recipe_file));
        if let Some(dir) = &spec.init_from {
            learner_args.extend([s("--init-from"), s(dir.display())]);
        }
        if let Some(device) = &spec.learner_device {
            learner_args.extend([s("--device"), device.clone()]);
        }
        let learner = launcher.start("learner", &learner_args, true)?;
        let learner_url = learner.url().unwrap_or_default();
        let evaluator = launcher.start(
            "evaluator",
            &[
                s("evaluator"),
                s("--listen"),
                s("127.0.0.1:0"),
                s("--learner"),
                learner_url.clone(),
                s("--data"),
                data.clone(),
                s("--store"),
                s(spec.run.join("evaluator").display()),
            ],
            true,
        )?;
        let evaluator_url = evaluator.url().unwrap_or_default();
        let mut workers = Vec::with_capacity(spec.workers);
        for i in 1..=spec.workers {
            let mut args = vec![
                s("worker"),
                s("--learner"),
                learner_url.clone(),
                s("--data"),
                data.clone(),
                s("--id"),
                format!("local-{i}"),
                s("--seed"),
                s(i),
            ];
            args.extend(recipe_file_args(&recipe_file));
            workers.push(launcher.start(&format!("worker-{i}"), &args, false)?);
        }
        Ok(LocalCluster {
            workers,
            evaluator,
            learner,
            learner_url,
            evaluator_url,
            steps: spec.steps,
            token: spec.token.clone(),
            status_patience: spec.status_patience,
        })
    }

    /// Every process with its log, learner first.
    pub fn services(&self) -> impl Iterator<Item = &Service> {
        [&self.learner, &self.evaluator]
            .into_iter()
            .chain(self.workers.iter())
    }

    pub fn learner_remote(&self) -> neonav_proto::Remote {
        neonav_proto::Remote::new(&self.learner_url, self.token.clone())
    }

    /// Polls the learner's status every half second, handing each to `progress`, until
    /// the learner has written the checkpoint of the last update; returns the final status.
    /// A learner that exits first is an error naming its log. One that is running but does
    /// not answer (a machine loaded by other work can hold an answer past the call's
    /// deadline, and its connection is then dropped) is asked again until
    /// the spec's status patience has passed without an answer.
    pub async fn train(
        &mut self,
        mut progress: impl FnMut(&LearnerStatus),
    ) -> Result<LearnerStatus> {
        let mut client = self.learner_remote().learner().await?;
        let final_id = neonav_model::checkpoint::dir_name(self.steps);
        let mut last_answer = std::time::Instant::now();
        loop {
            let status = match neonav_proto::answered(
                "the learner's status",
                client.get_status(GetStatusRequest {}),
            )
            .await
            {
                Ok(status) => status,
                // A frozen learner misses the deadline, and then the keepalive drops its
                // connection (unavailable) until the channel connects again.
                Err(
                    e @ (neonav_proto::CallError::NoAnswer { .. }
                    | neonav_proto::CallError::Refused {
                        code: tonic::Code::Unavailable,
                        ..
                    }),
                ) => {
                    self.learner.check_running()?;
                    let silent = last_answer.elapsed();
                    if silent >= self.status_patience {
                        return Err(ClusterError::LearnerSilent {
                            silent_s: silent.as_secs(),
                            log: self.learner.log().to_path_buf(),
                            source: e,
                        });
                    }
                    tracing::warn!(
                        silent_s = silent.as_secs(),
                        patience_s = self.status_patience.as_secs(),
                        "{e}; the learner still runs, asking again"
                    );
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    continue;
                }
                Err(e) => return Err(e.into()),
            };
            last_answer = std::time::Instant::now();
            progress(&status);
            if status.latest_checkpoint >= final_id {
                return Ok(status);
            }
            self.learner.check_running()?;
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
}
