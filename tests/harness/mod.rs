//! What the end-to-end service tests share: the binary, processes that die with the test,
//! a tiny benchmark, services started on free ports, status calls and hand-made shards.
//! Each test binary uses a part of it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use neonav_proto::v1::{GetStatusRequest, LearnerStatus, Observation, Shard, ShardData, ShardStep};

pub const BIN: &str = env!("CARGO_BIN_EXE_neonav");

/// A child process that is killed when the test lets go of it.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A temporary directory with a tiny benchmark in `data/` and room for a run in `run/`.
pub fn fixture() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run) = (tmp.path().join("data"), tmp.path().join("run"));
    tiny_dataset(&data);
    (tmp, data, run)
}

pub fn tiny_dataset(dir: &Path) {
    succeeds(
        Command::new(BIN)
            .args([
                "scenes", "generate", "--preset", "tiny", "--train", "2", "--test", "1",
            ])
            .args(["--tasks", "40", "--out"])
            .arg(dir),
    );
}

/// Starts a learner on a free port and returns it with its URL.
pub fn learner(data: &Path, run: &Path, extra: &[&str]) -> (Proc, String) {
    learner_on("127.0.0.1:0", data, run, extra)
}

pub fn learner_on(listen: &str, data: &Path, run: &Path, extra: &[&str]) -> (Proc, String) {
    let mut cmd = Command::new(BIN);
    learner_args(&mut cmd, listen, data, run).args(extra);
    announced(cmd, "learner")
}

/// The arguments of a tiny-preset learner on `listen`, added to `cmd` (which may run the
/// binary some other way, inside a network namespace).
pub fn learner_args<'a>(
    cmd: &'a mut Command,
    listen: &str,
    data: &Path,
    run: &Path,
) -> &'a mut Command {
    cmd.args(["learner", "--listen", listen, "--preset", "tiny", "--data"])
        .arg(data)
        .arg("--run")
        .arg(run)
}

/// Starts a service and waits for its "NAME listening on ADDR" line.
pub fn announced(mut cmd: Command, name: &str) -> (Proc, String) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix(&format!("{name} listening on "))
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    (Proc(child), format!("http://{addr}"))
}

pub fn worker(url: &str, data: &Path, id: &str, extra: &[&str]) -> Proc {
    Proc(
        Command::new(BIN)
            .args(["worker", "--learner", url, "--id", id])
            .arg("--data")
            .arg(data)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    )
}

/// Starts an evaluator on a free port for the learner at `learner`.
pub fn evaluator(learner: &str, data: &Path, store: &Path) -> (Proc, String) {
    let mut cmd = Command::new(BIN);
    cmd.args([
        "evaluator",
        "--listen",
        "127.0.0.1:0",
        "--learner",
        learner,
        "--data",
    ])
    .arg(data)
    .arg("--store")
    .arg(store);
    announced(cmd, "evaluator")
}

/// Writes a job's episode rows to `csv` and checks that there are `episodes` of them, each
/// one action long (what a stop threshold of 0 gives).
pub fn assert_every_episode_stopped_at_once(
    eval_url: &str,
    job: &str,
    csv: &Path,
    episodes: usize,
) {
    succeeds(
        Command::new(BIN)
            .args(["eval", "show", "--evaluator", eval_url, job, "--csv"])
            .arg(csv),
    );
    let rows = std::fs::read_to_string(csv).unwrap();
    assert_eq!(rows.lines().count(), episodes + 1, "{rows}");
    for line in rows.lines().skip(1) {
        assert_eq!(line.split(',').nth(5), Some("1"), "{line}");
    }
}

/// Asks the evaluator at `eval_url` for an evaluation (`neonav eval request --json ARGS`)
/// and returns the job's id.
pub fn eval_request(eval_url: &str, args: &[&str]) -> String {
    let out = succeeds(
        Command::new(BIN)
            .args(["eval", "request", "--json", "--evaluator", eval_url])
            .args(args),
    );
    let job: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    job["job_id"].as_str().unwrap().to_string()
}

/// The job `job` as the evaluator at `eval_url` shows it (`neonav eval show --json`).
pub fn eval_show(eval_url: &str, job: &str) -> serde_json::Value {
    let out =
        succeeds(Command::new(BIN).args(["eval", "show", "--json", "--evaluator", eval_url, job]));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Runs a finished command line and checks that it succeeded.
pub fn succeeds(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

pub fn status(url: &str) -> LearnerStatus {
    rt().block_on(async {
        let mut c = neonav_proto::Remote::new(url, None)
            .learner()
            .await
            .unwrap();
        c.get_status(GetStatusRequest {})
            .await
            .unwrap()
            .into_inner()
    })
}

pub fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The counters a worker prints when it ends.
pub fn worker_counters(p: Proc) -> serde_json::Value {
    let mut p = p;
    let out = p.0.stdout.take().unwrap();
    let status = p.0.wait().unwrap();
    assert!(status.success(), "worker failed");
    let line = BufReader::new(out).lines().last().unwrap().unwrap();
    serde_json::from_str(&line).unwrap()
}

/// One worker rolls out `max_shards` shards for the learner at `url` and delivers them;
/// then waits until the learner has written checkpoint `id` in `run`.
pub fn feed_until_checkpoint(url: &str, data: &Path, run: &Path, max_shards: &str, id: &str) {
    worker_counters(worker(url, data, "w", &["--max-shards", max_shards]));
    wait_for("a checkpoint", Duration::from_secs(60), || {
        checkpoint_ids(run).iter().any(|c| c == id)
    });
}

/// SIGTERM to a process of the test's own.
pub fn term(pid: u32) {
    let sent = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
}

/// SIGTERMs a worker that has reconnected at least once and checks, from the counters it
/// prints, that it left nothing pending and every shard it queued was acked.
pub fn stop_reconnected_worker_with_every_shard_acked(w: Proc) {
    term(w.0.id());
    let c = worker_counters(w);
    assert_eq!(c["pending"], 0, "{c}");
    assert!(
        c["connects"].as_u64().unwrap() >= 2,
        "the worker reconnected: {c}"
    );
    assert_eq!(
        c["accepted"].as_u64().unwrap() + c["duplicate"].as_u64().unwrap(),
        c["queued"].as_u64().unwrap(),
        "every shard was acked: {c}"
    );
}

pub fn checkpoint_ids(run: &Path) -> Vec<String> {
    let mut ids: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("step-"))
                .collect()
        })
        .unwrap_or_default();
    ids.sort();
    ids
}

pub fn shard_data() -> ShardData {
    ShardData {
        policy_version: 1,
        scene: "hand-made".into(),
        height: 16,
        width: 16,
        max_depth_m: 10.0,
        observations: vec![Observation {
            depth_mm: (0..256u16)
                .flat_map(|d| (d * 10).to_le_bytes())
                .collect::<Vec<u8>>()
                .into(),
            rgb: Default::default(),
        }],
        steps: vec![ShardStep {
            panorama: vec![0; 4],
            target: 0,
            next: 0,
            label: 0,
            previous: Some(4),
            collision_mask: 0b10,
            stop: false,
            distance: 3,
            executed: 0,
            ..Default::default()
        }],
    }
}

/// Sealed the way workers seal them, from the worker "probe".
pub fn seal(sequence: u64, data: &ShardData) -> Shard {
    let probe = neonav_worker::shard::Sender {
        worker_id: "probe".into(),
        incarnation: 1,
    };
    neonav_worker::shard::seal(&probe, sequence, data)
}
