//! Every statement the store runs, one method each, with typed parameters: no SQL is
//! spliced from strings, and a row is read by column name.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use neonav_env::metrics::Metrics;
use rusqlite::{Connection, OptionalExtension, params};

use super::schema::RESUMMARISE;
use super::{CheckpointKey, Job, JobPage, JobSpec, JobWithRows, Row, State};

/// The columns a `Job` is read from (`job_from_row`), the done count from the summaries.
const JOB_COLUMNS: &str = "id, checkpoint, split, tasks, seed, greedy, state, step, variant, total, error, created, (SELECT COALESCE(SUM(episodes), 0) FROM scene_summaries s WHERE s.job = jobs.id) AS episodes_done, stop_threshold, run_id, checkpoint_sha256, seq, revisit_penalty";

fn job_from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Job> {
    let code: i64 = r.get("state")?;
    // A code this build does not know (a store written by another version, or edited by
    // hand) is an error naming it, never a job silently read as failed.
    let state = State::from_code(code).ok_or_else(|| {
        rusqlite::Error::FromSqlConversionFailure(
            6,
            rusqlite::types::Type::Integer,
            format!("jobs.state: unknown state code {code}").into(),
        )
    })?;
    Ok(Job {
        id: r.get("id")?,
        spec: JobSpec {
            checkpoint: r.get("checkpoint")?,
            split: r.get("split")?,
            tasks: r.get("tasks")?,
            seed: r.get::<_, i64>("seed")? as u64,
            greedy: r.get::<_, i64>("greedy")? != 0,
            stop_threshold: r.get::<_, f64>("stop_threshold")? as f32,
            revisit_penalty: r.get::<_, f64>("revisit_penalty")? as f32,
            run_id: r.get("run_id")?,
            checkpoint_sha256: r.get("checkpoint_sha256")?,
        },
        state,
        step: r.get::<_, i64>("step")? as u64,
        variant: r.get("variant")?,
        episodes_total: r.get("total")?,
        error: r.get("error")?,
        created: r.get("created")?,
        episodes_done: r.get("episodes_done")?,
    })
}

pub(super) struct Store {
    pub conn: Connection,
    pub path: PathBuf,
}

impl Store {
    pub fn create(&mut self, spec: JobSpec) -> rusqlite::Result<Job> {
        let next: i64 =
            self.conn
                .query_row("SELECT COALESCE(MAX(seq), 0) + 1 FROM jobs", [], |r| {
                    r.get(0)
                })?;
        let id = format!("eval-{next:06}");
        let created = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs() as i64)
            .unwrap_or(0);
        self.conn.execute(
            "INSERT INTO jobs (id, checkpoint, split, tasks, seed, greedy, state, created, stop_threshold, run_id, checkpoint_sha256, revisit_penalty) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
            params![id, spec.checkpoint, spec.split, spec.tasks, spec.seed as i64, spec.greedy as i64, State::Queued.code(), created, f64::from(spec.stop_threshold), spec.run_id, spec.checkpoint_sha256, f64::from(spec.revisit_penalty)],
        )?;
        self.job(&id)?.ok_or(rusqlite::Error::QueryReturnedNoRows)
    }

    pub fn started(&self, id: &str, step: u64, variant: &str, total: u32) -> rusqlite::Result<()> {
        self.conn.execute(
            "UPDATE jobs SET state = ?2, step = ?3, variant = ?4, total = ?5 WHERE id = ?1",
            params![id, State::Running.code(), step as i64, variant, total],
        )?;
        Ok(())
    }

    pub fn finish(&self, id: &str, state: State, error: &str) -> rusqlite::Result<()> {
        self.conn.execute(
            "UPDATE jobs SET state = ?2, error = ?3 WHERE id = ?1",
            params![id, state.code(), error],
        )?;
        Ok(())
    }

    pub fn job(&self, id: &str) -> rusqlite::Result<Option<Job>> {
        self.conn
            .query_row(
                &format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1"),
                [id],
                job_from_row,
            )
            .optional()
    }

    pub fn get(&self, id: &str) -> rusqlite::Result<Option<JobWithRows>> {
        let Some(job) = self.job(id)? else {
            return Ok(None);
        };
        let mut stmt = self.conn.prepare(
            "SELECT scene, task, success, spl, collisions, actions, shortest FROM episodes WHERE job = ?1 ORDER BY scene, task",
        )?;
        let rows = stmt
            .query_map([id], |r| {
                Ok(Row {
                    scene: r.get("scene")?,
                    task: r.get("task")?,
                    success: r.get::<_, i64>("success")? != 0,
                    spl: r.get("spl")?,
                    collisions: r.get("collisions")?,
                    actions: r.get("actions")?,
                    shortest: r.get("shortest")?,
                })
            })?
            .collect::<rusqlite::Result<Vec<_>>>()?;
        Ok(Some((job, rows)))
    }

    /// Every job, newest first.
    pub fn all_jobs(&self) -> rusqlite::Result<Vec<Job>> {
        let mut stmt = self
            .conn
            .prepare_cached(&format!("SELECT {JOB_COLUMNS} FROM jobs ORDER BY seq DESC"))?;
        stmt.query_map([], job_from_row)?.collect()
    }

    /// Queued and running jobs, oldest first.
    pub fn unfinished_jobs(&self) -> rusqlite::Result<Vec<Job>> {
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE state IN (?1, ?2) ORDER BY seq ASC"
        ))?;
        stmt.query_map(
            params![State::Queued.code(), State::Running.code()],
            job_from_row,
        )?
        .collect()
    }

    /// The checkpoints (name and meta.json hash) that have a job; a job stored before the
    /// hash was kept gives an empty one, which matches no checkpoint.
    pub fn evaluated_checkpoints(&self) -> rusqlite::Result<BTreeSet<CheckpointKey>> {
        let mut stmt = self
            .conn
            .prepare_cached("SELECT DISTINCT checkpoint, checkpoint_sha256 FROM jobs")?;
        stmt.query_map([], |r| {
            Ok((r.get("checkpoint")?, r.get("checkpoint_sha256")?))
        })?
        .collect()
    }

    /// One job's per-scene metrics, from its summaries.
    fn scene_metrics(&self, job: &str) -> rusqlite::Result<BTreeMap<String, Metrics>> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT scene, episodes, success, spl, collisions FROM scene_summaries WHERE job = ?1",
        )?;
        stmt.query_map([job], |r| {
            let episodes = r.get::<_, i64>("episodes")?.max(0) as usize;
            let mean = |sum: f64| sum / episodes.max(1) as f64;
            Ok((
                r.get::<_, String>("scene")?,
                Metrics {
                    episodes,
                    success: mean(r.get("success")?),
                    spl: mean(r.get("spl")?),
                    collisions: mean(r.get("collisions")?),
                },
            ))
        })?
        .collect()
    }

    /// Up to `size` jobs older than `before` (a job's `seq`; `None`: from the newest),
    /// newest first, with their per-scene metrics.
    pub fn page(&self, before: Option<i64>, size: usize) -> rusqlite::Result<JobPage> {
        let mut stmt = self.conn.prepare_cached(&format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE seq < ?1 ORDER BY seq DESC LIMIT ?2"
        ))?;
        let mut rows: Vec<(Job, i64)> = stmt
            .query_map(params![before.unwrap_or(i64::MAX), size as i64 + 1], |r| {
                Ok((job_from_row(r)?, r.get::<_, i64>("seq")?))
            })?
            .collect::<rusqlite::Result<_>>()?;
        let next = (rows.len() > size).then(|| rows[size - 1].1);
        rows.truncate(size);
        let jobs = rows
            .into_iter()
            .map(|(job, _)| {
                let scenes = self.scene_metrics(&job.id)?;
                Ok((job, scenes))
            })
            .collect::<rusqlite::Result<_>>()?;
        Ok(JobPage { jobs, next })
    }

    pub fn add_rows(&mut self, id: &str, rows: &[Row]) -> rusqlite::Result<()> {
        let tx = self.conn.transaction()?;
        {
            let mut stmt = tx.prepare(
                "INSERT OR REPLACE INTO episodes (job, scene, task, success, spl, collisions, actions, shortest) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            )?;
            for r in rows {
                stmt.execute(params![
                    id,
                    r.scene,
                    r.task,
                    r.success as i64,
                    r.spl,
                    r.collisions,
                    r.actions,
                    r.shortest
                ])?;
            }
            // A resumed job may store a chunk again; recomputing keeps the sums exact.
            let scenes: BTreeSet<&str> = rows.iter().map(|r| r.scene.as_str()).collect();
            let mut resummarise = tx.prepare(RESUMMARISE)?;
            for scene in scenes {
                resummarise.execute(params![id, scene])?;
            }
        }
        tx.commit()
    }
}
