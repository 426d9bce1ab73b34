//! The `neonav.v1.Evaluator` gRPC service. Requests are checked, resolved against the
//! learner's checkpoints, stored as jobs and queued for the runner; reads come from the
//! results store.

use std::collections::BTreeMap;
use std::time::Duration;

use neonav_env::metrics::{Metrics as EpisodeMetrics, Summary};
use neonav_model::acting::agent::{
    DEFAULT_REVISIT_PENALTY, DEFAULT_STOP_THRESHOLD, check_revisit_penalty, check_stop_threshold,
};
use neonav_model::checkpoint;
use neonav_proto::v1::evaluator_server::Evaluator;
use neonav_proto::v1::{
    CheckpointInfo, EpisodeRow, Evaluation, EvaluationProgress, GetEvaluationRequest, JobState,
    ListEvaluationsRequest, ListEvaluationsResponse, Metrics, RequestEvaluationRequest,
    RequestEvaluationResponse, SceneMetrics, WatchEvaluationRequest,
};
use tokio::sync::mpsc;
use tonic::{Request, Response, Status};

use crate::error::EvaluatorError;
use crate::store::{DEFAULT_PAGE_SIZE, Job, JobSpec, MAX_PAGE_SIZE, Row, State, StoreHandle};

use neonav_proto::serving::ResponseStream;

#[derive(Clone)]
pub struct EvaluatorService {
    pub store: StoreHandle,
    pub queue: mpsc::Sender<String>,
    pub learner: neonav_proto::Remote,
    /// Split name → number of tasks in its file.
    pub splits: std::collections::BTreeMap<String, usize>,
    /// The jobs' checkpoint copies.
    pub copies: std::sync::Arc<crate::jobs::Copies>,
}

fn internal(e: EvaluatorError) -> Status {
    Status::internal(e.to_string())
}

fn job_state(s: State) -> JobState {
    match s {
        State::Queued => JobState::Queued,
        State::Running => JobState::Running,
        State::Done => JobState::Done,
        State::Failed => JobState::Failed,
    }
}

fn metrics(m: &EpisodeMetrics) -> Metrics {
    Metrics {
        success: m.success,
        spl: m.spl,
        collisions: m.collisions,
        episodes: m.episodes as u32,
    }
}

/// A stored job as the wire shows it, from its per-scene metrics; `episodes` are the
/// per-episode rows when the caller asked for them.
pub fn evaluation(
    job: &Job,
    per_scene: &BTreeMap<String, EpisodeMetrics>,
    episodes: &[Row],
) -> Evaluation {
    Evaluation {
        job_id: job.id.clone(),
        checkpoint: job.spec.checkpoint.clone(),
        step: job.step,
        split: job.spec.split.clone(),
        tasks: job.spec.tasks,
        seed: job.spec.seed,
        greedy: job.spec.greedy,
        stop_threshold: job.spec.stop_threshold,
        revisit_penalty: job.spec.revisit_penalty,
        state: job_state(job.state) as i32,
        episodes_done: job.episodes_done,
        episodes_total: job.episodes_total,
        overall: Some(metrics(&EpisodeMetrics::pooled(per_scene.values()))),
        scenes: per_scene
            .iter()
            .map(|(scene, m)| SceneMetrics {
                scene: scene.clone(),
                metrics: Some(metrics(m)),
            })
            .collect(),
        episodes: episodes
            .iter()
            .map(|r| EpisodeRow {
                scene: r.scene.clone(),
                task_id: r.task,
                success: r.success,
                spl: r.spl,
                collisions: r.collisions,
                actions: r.actions,
                shortest: r.shortest,
            })
            .collect(),
        error: job.error.clone(),
        created: job.created,
        variant: job.variant.clone(),
        run_id: job.spec.run_id.clone(),
        checkpoint_sha256: job.spec.checkpoint_sha256.clone(),
    }
}

impl EvaluatorService {
    /// The learner's id for `requested` ("latest" or a checkpoint id that exists there).
    /// The learner's checkpoint `requested` (an id, or `latest`), as it describes it.
    async fn resolve(&self, requested: &str) -> Result<CheckpointInfo, Status> {
        if requested != "latest" && checkpoint::parse_dir_name(requested).is_none() {
            return Err(Status::invalid_argument(format!(
                "checkpoint: {requested:?} is neither \"latest\" nor an id like step-0000000100"
            )));
        }
        crate::fetch::describe(&self.learner, requested)
            .await
            .map_err(|e| match e {
                EvaluatorError::Unreachable(reason) => {
                    Status::unavailable(format!("the learner: {reason}"))
                }
                EvaluatorError::NoCheckpoint(_) => {
                    Status::not_found(format!("checkpoint: the learner has no {requested:?}"))
                }
                // The learner refused the listing itself (a token without the right, say).
                EvaluatorError::Learner(answer) => Status::failed_precondition(format!(
                    "the learner refused its checkpoint list: {answer}"
                )),
                e => Status::internal(e.to_string()),
            })
    }

    /// Stores the job, has its checkpoint copied at once (so that it is not lost to the
    /// learner's pruning while the job waits), and queues it.
    pub async fn submit(&self, spec: JobSpec) -> Result<Job, Status> {
        let job = self.store.create(spec).await.map_err(internal)?;
        self.copies.pin_in_background(&job);
        self.queue
            .send(job.id.clone())
            .await
            .map_err(|_| Status::unavailable("the evaluator is shutting down"))?;
        Ok(job)
    }
}

#[tonic::async_trait]
impl Evaluator for EvaluatorService {
    async fn request_evaluation(
        &self,
        request: Request<RequestEvaluationRequest>,
    ) -> Result<Response<RequestEvaluationResponse>, Status> {
        let r = request.into_inner();
        let split = if r.split.is_empty() {
            "test".to_string()
        } else {
            r.split
        };
        let Some(&available) = self.splits.get(&split) else {
            return Err(Status::invalid_argument(format!(
                "split: {split:?} has no task file (have: {})",
                self.splits.keys().cloned().collect::<Vec<_>>().join(", ")
            )));
        };
        if r.tasks as usize > available {
            return Err(Status::invalid_argument(format!(
                "tasks: {} asked, the {split} task file has {available}",
                r.tasks
            )));
        }
        let stop_threshold = r.stop_threshold.unwrap_or(DEFAULT_STOP_THRESHOLD);
        check_stop_threshold(stop_threshold)
            .map_err(|e| Status::invalid_argument(format!("stop_threshold: {e}")))?;
        let revisit_penalty = r.revisit_penalty.unwrap_or(DEFAULT_REVISIT_PENALTY);
        check_revisit_penalty(revisit_penalty)
            .map_err(|e| Status::invalid_argument(format!("revisit_penalty: {e}")))?;
        let info = self
            .resolve(if r.checkpoint.is_empty() {
                "latest"
            } else {
                &r.checkpoint
            })
            .await?;
        if info.sha256.is_empty() {
            return Err(Status::failed_precondition(format!(
                "checkpoint: the learner gives no hash for {:?}; it is older than this evaluator",
                info.id
            )));
        }
        let checkpoint = info.id.clone();
        let job = self
            .submit(JobSpec {
                checkpoint: checkpoint.clone(),
                split,
                tasks: r.tasks,
                seed: r.seed,
                greedy: r.greedy,
                stop_threshold,
                revisit_penalty,
                run_id: info.run_id,
                checkpoint_sha256: info.sha256,
            })
            .await?;
        metrics::counter!("neonav_evaluator_requests_total").increment(1);
        tracing::info!(job = %job.id, %checkpoint, sha256 = %job.spec.checkpoint_sha256, "evaluation queued");
        Ok(Response::new(RequestEvaluationResponse {
            job_id: job.id,
            checkpoint,
        }))
    }

    type WatchEvaluationStream = ResponseStream<EvaluationProgress>;

    async fn watch_evaluation(
        &self,
        request: Request<WatchEvaluationRequest>,
    ) -> Result<Response<Self::WatchEvaluationStream>, Status> {
        let id = request.into_inner().job_id;
        if self.store.job(&id).await.map_err(internal)?.is_none() {
            return Err(Status::not_found(format!("job_id: no job {id:?}")));
        }
        let (tx, rx) = mpsc::channel(16);
        let store = self.store.clone();
        tokio::spawn(async move {
            let mut last = None;
            loop {
                let job = match store.job(&id).await {
                    Ok(Some(job)) => job,
                    Ok(None) => break,
                    Err(e) => {
                        let _ = tx.send(Err(internal(e))).await;
                        break;
                    }
                };
                let progress = EvaluationProgress {
                    job_id: job.id.clone(),
                    state: job_state(job.state) as i32,
                    episodes_done: job.episodes_done,
                    episodes_total: job.episodes_total,
                    error: job.error.clone(),
                };
                if last.as_ref() != Some(&progress) {
                    if tx.send(Ok(progress.clone())).await.is_err() {
                        break;
                    }
                    last = Some(progress);
                }
                if job.state.finished() {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn get_evaluation(
        &self,
        request: Request<GetEvaluationRequest>,
    ) -> Result<Response<Evaluation>, Status> {
        let id = request.into_inner().job_id;
        match self.store.get(&id).await.map_err(internal)? {
            Some((job, rows)) => {
                let results: Vec<_> = rows.iter().map(Row::to_result).collect();
                let per_scene = Summary::of(&results).per_scene;
                Ok(Response::new(evaluation(&job, &per_scene, &rows)))
            }
            None => Err(Status::not_found(format!("job_id: no job {id:?}"))),
        }
    }

    async fn list_evaluations(
        &self,
        request: Request<ListEvaluationsRequest>,
    ) -> Result<Response<ListEvaluationsResponse>, Status> {
        let request = request.into_inner();
        let size = match request.page_size as usize {
            0 => DEFAULT_PAGE_SIZE,
            n if n > MAX_PAGE_SIZE => {
                return Err(Status::invalid_argument(format!(
                    "page_size: {n} is more than {MAX_PAGE_SIZE}"
                )));
            }
            n => n,
        };
        let before = match request.page_token.as_str() {
            "" => None,
            token => Some(
                token
                    .parse::<i64>()
                    .ok()
                    .filter(|&t| t > 0)
                    .ok_or_else(|| {
                        Status::invalid_argument(format!(
                            "page_token: {token:?} is not a token this evaluator gave"
                        ))
                    })?,
            ),
        };
        let page = self.store.page(before, size).await.map_err(internal)?;
        let evaluations = page
            .jobs
            .iter()
            .map(|(job, per_scene)| evaluation(job, per_scene, &[]))
            .collect();
        Ok(Response::new(ListEvaluationsResponse {
            evaluations,
            next_page_token: page.next.map(|seq| seq.to_string()).unwrap_or_default(),
        }))
    }
}
