//! The service across faulty links, with real processes: a fault proxy (delay, bandwidth
//! cap, silent cut) between workers or the evaluator and the learner, and a private network
//! namespace whose loopback goes down. Every address is inside what a test creates: the
//! proxy listens on 127.0.0.1, and a namespace has only its own loopback.
//!
//! Each test asserts the figure it is about (time to resume, rate through a cap, bytes
//! copied again) and prints it.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod harness;
mod proxy;

use harness::*;

#[test]
fn a_slow_link_for_a_whole_run_delivers_every_shard_within_its_cap() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &[]);
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    // 40 ms each way and 256 KiB/s: a link across a continent, with little room.
    const CAP: u64 = 256 * 1024;
    link.delay(Duration::from_millis(40));
    link.cap(CAP);
    let started = Instant::now();
    let c = worker_counters(worker(
        &link.url(),
        &data,
        "far",
        &["--window", "8", "--max-shards", "40"],
    ));
    let took = started.elapsed().as_secs_f64();
    let (sent, _) = link.bytes();
    let rate = sent as f64 / took;
    eprintln!(
        "40 shards, {sent} bytes over the slow link in {took:.1} s: {:.0} KiB/s against a cap of {} KiB/s",
        rate / 1024.0,
        CAP / 1024
    );
    assert_eq!(c["accepted"], 40, "{c}");
    assert_eq!(c["pending"], 0, "{c}");
    assert_eq!(c["rejected"], 0, "{c}");
    assert!(
        rate <= CAP as f64 * 1.05,
        "{rate:.0} B/s through a cap of {CAP} B/s"
    );
    assert_eq!(status(&url).shards_accepted, 40);
    wait_for("training on what came", Duration::from_secs(60), || {
        status(&url).step >= 1
    });
}

#[test]
fn a_worker_sigkilled_during_a_partition_and_restarted_delivers_again_without_a_conflict() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &[]);
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    let mut first = worker(&link.url(), &data, "pod-0", &["--window", "8"]);
    wait_for("shards through the link", Duration::from_secs(60), || {
        status(&url).shards_accepted >= 3
    });
    link.cut();
    std::thread::sleep(Duration::from_secs(2));
    let before = status(&url);
    // The process dies where it stands, with shards unacked behind the dead link.
    first.0.kill().unwrap();
    first.0.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    link.heal();

    // Its replacement takes the same name, as a restarted pod does.
    let healed = Instant::now();
    let second = worker(&link.url(), &data, "pod-0", &["--window", "8"]);
    wait_for(
        "delivery from the restarted worker",
        Duration::from_secs(60),
        || status(&url).shards_accepted >= before.shards_accepted + 3,
    );
    eprintln!(
        "the restarted worker delivered 3 shards {:.1} s after the heal",
        healed.elapsed().as_secs_f64()
    );
    assert!(healed.elapsed() <= Duration::from_secs(15));
    let after = status(&url);
    assert_eq!(
        after.worker_id_conflicts, 0,
        "a restart under the same name is not a second live process"
    );
    // The new incarnation numbers from 1 again, and none of its shards is taken for a
    // resend of the old one's.
    term(second.0.id());
    let c = worker_counters(second);
    assert_eq!(c["duplicate"], 0, "{c}");
    assert_eq!(c["pending"], 0, "{c}");
    assert_eq!(c["accepted"], c["queued"], "{c}");
}

#[test]
fn a_cut_while_the_evaluator_copies_a_checkpoint_is_waited_out_and_the_copy_made_again() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run) = (tmp.path().join("data"), tmp.path().join("run"));
    tiny_dataset(&data);
    let (_learner, url) = learner(&data, &run, &["--steps", "2", "--checkpoint-every", "2"]);
    feed_until_checkpoint(&url, &data, &run, "30", "step-0000000002");
    let size: u64 = std::fs::read_dir(run.join("checkpoints/step-0000000002"))
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum();
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    // A copy of at least 6 s, so that the cut surely falls inside it.
    link.cap((size / 6).max(1024));
    let store = tmp.path().join("store");
    let (_evaluator, eval_url) = evaluator(&link.url(), &data, &store);
    let job = eval_request(
        &eval_url,
        &["--checkpoint", "step-0000000002", "--tasks", "10"],
    );
    let show = || eval_show(&eval_url, &job);
    // Cut once a fifth of the checkpoint has come through.
    let base = link.bytes().1;
    wait_for("the copy to be under way", Duration::from_secs(60), || {
        link.bytes().1 >= base + size / 5
    });
    link.cut();
    let copied_at_cut = link.bytes().1 - base;
    assert!(
        copied_at_cut < size,
        "the cut fell inside the copy: {copied_at_cut} of {size} bytes"
    );
    std::thread::sleep(Duration::from_secs(15));
    let during = show();
    assert!(
        during["state"] != "failed" && during["state"] != "done",
        "a cut in the middle of a copy is no reason to fail the job: {during}"
    );
    let copies: Vec<String> = std::fs::read_dir(store.join("checkpoints"))
        .map(|d| {
            d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .filter(|n| !n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default();
    assert!(
        copies.is_empty(),
        "no copy before the whole checkpoint came: {copies:?}"
    );

    link.heal();
    link.cap(0);
    wait_for("the job after the heal", Duration::from_secs(120), || {
        show()["state"] == "done"
    });
    let copied = link.bytes().1 - base;
    eprintln!(
        "cut after {copied_at_cut} of {size} bytes; {copied} bytes came in all, the copy made again whole"
    );
    assert!(
        copied >= copied_at_cut + size,
        "the checkpoint was copied again from its start: {copied} bytes in all"
    );
    assert_eq!(show()["episodes_done"], 10);
    let leftovers: Vec<String> = std::fs::read_dir(store.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// A private network namespace for one test, deleted with it. `None` where namespaces are
/// refused (not root, or no `ip`).
struct Namespace(String);

impl Namespace {
    fn create(tag: &str) -> Option<Namespace> {
        let name = format!("neonav-{tag}-{}", std::process::id());
        let made = Command::new("ip")
            .args(["netns", "add", &name])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if !made {
            return None;
        }
        let ns = Namespace(name);
        ns.loopback(true);
        Some(ns)
    }

    fn loopback(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        succeeds(Command::new("ip").args(["-n", &self.0, "link", "set", "lo", state]));
    }

    /// A command that runs `neonav` inside the namespace.
    fn neonav(&self) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.0, BIN]);
        cmd
    }

    fn status(&self, url: &str) -> serde_json::Value {
        let out = succeeds(self.neonav().args(["status", "--json", "--learner", url]));
        serde_json::from_slice(&out.stdout).unwrap()
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["netns", "delete", &self.0])
            .status();
    }
}

#[test]
fn loopback_down_for_15_s_in_a_private_namespace_and_delivery_resumes_within_10_s() {
    let Some(ns) = Namespace::create("lo") else {
        eprintln!("skipped: network namespaces are refused here (needs root and iproute2)");
        return;
    };
    let (_tmp, data, run) = fixture();
    let mut cmd = ns.neonav();
    learner_args(&mut cmd, "127.0.0.1:0", &data, &run);
    // `ip netns exec` execs neonav, so the process is the learner itself.
    let (_learner, url) = announced(cmd, "learner");
    let mut cmd = ns.neonav();
    cmd.args([
        "worker",
        "--learner",
        &url,
        "--id",
        "w",
        "--window",
        "8",
        "--data",
    ])
    .arg(&data)
    .stdout(Stdio::piped())
    .stderr(Stdio::inherit());
    let w = Proc(cmd.spawn().unwrap());
    let accepted = |ns: &Namespace| ns.status(&url)["shards_accepted"].as_u64().unwrap();
    wait_for(
        "shards inside the namespace",
        Duration::from_secs(60),
        || accepted(&ns) >= 3,
    );

    ns.loopback(false);
    std::thread::sleep(Duration::from_secs(15));
    ns.loopback(true);
    let restored = Instant::now();
    let during = accepted(&ns);
    wait_for(
        "delivery after the restore",
        Duration::from_secs(60),
        || accepted(&ns) > during,
    );
    let resumed = restored.elapsed();
    eprintln!(
        "delivery resumed {:.1} s after the loopback came back",
        resumed.as_secs_f64()
    );
    assert!(resumed <= Duration::from_secs(10), "{resumed:?}");
    stop_reconnected_worker_with_every_shard_acked(w);
}

#[test]
fn a_silent_cut_is_noticed_and_delivery_resumes_within_10_s_of_the_heal() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &[]);
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    let w = worker(&link.url(), &data, "w", &["--window", "8"]);
    wait_for("shards through the proxy", Duration::from_secs(60), || {
        status(&url).shards_accepted >= 3
    });

    // Twenty seconds of a link that swallows everything, without a reset or a close.
    link.cut();
    std::thread::sleep(Duration::from_secs(2));
    let during = status(&url).shards_accepted;
    std::thread::sleep(Duration::from_secs(18));
    assert_eq!(
        status(&url).shards_accepted,
        during,
        "nothing gets through a cut link"
    );

    link.heal();
    let healed = Instant::now();
    wait_for("delivery after the heal", Duration::from_secs(60), || {
        status(&url).shards_accepted > during
    });
    let resumed = healed.elapsed();
    eprintln!(
        "delivery resumed {:.1} s after the heal",
        resumed.as_secs_f64()
    );
    assert!(
        resumed <= Duration::from_secs(10),
        "delivery resumed {resumed:?} after the heal, more than 10 s"
    );

    // Nothing acked was lost, and what the cut swallowed was sent again.
    stop_reconnected_worker_with_every_shard_acked(w);
}

#[test]
fn sigterm_stops_a_learner_with_workers_connected_and_a_worker_on_a_dead_link_within_its_deadline()
{
    let (_tmp, data, run) = fixture();
    let (mut learner, url) = learner(&data, &run, &[]);
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    // One worker straight to the learner, one through the link that will die.
    let _direct = worker(&url, &data, "direct", &["--window", "8"]);
    let mut cut_off = Proc(
        Command::new(BIN)
            .args(["worker", "--learner", &link.url(), "--id", "cut", "--data"])
            .arg(&data)
            .args(["--window", "8", "--drain-deadline-secs", "3"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Read as it comes, so that a full pipe never blocks the worker.
    let cut_off_log = {
        let mut stderr = cut_off.0.stderr.take().unwrap();
        std::thread::spawn(move || {
            let mut text = String::new();
            std::io::Read::read_to_string(&mut stderr, &mut text).ok();
            text
        })
    };
    wait_for(
        "training with both workers",
        Duration::from_secs(60),
        || {
            let s = status(&url);
            s.step >= 2 && s.shards_accepted >= 6
        },
    );

    let asked = Instant::now();
    term(learner.0.id());
    let exit = loop {
        if let Some(exit) = learner.0.try_wait().unwrap() {
            break exit;
        }
        assert!(
            asked.elapsed() < Duration::from_secs(30),
            "the learner still runs 30 s after SIGTERM with workers connected"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    eprintln!(
        "the learner exited {:.1} s after SIGTERM",
        asked.elapsed().as_secs_f64()
    );
    assert!(exit.success(), "{exit:?}");
    assert!(
        asked.elapsed() <= Duration::from_secs(15),
        "exit took {:?}",
        asked.elapsed()
    );
    // Its last act was a checkpoint of where training stood.
    assert!(!checkpoint_ids(&run).is_empty(), "a final checkpoint");

    // With the learner gone and its link dead, the cut-off worker gives up at its deadline
    // and says what it could not deliver.
    link.cut();
    std::thread::sleep(Duration::from_secs(1));
    let asked = Instant::now();
    term(cut_off.0.id());
    let exit = cut_off.0.wait().unwrap();
    let took = asked.elapsed();
    eprintln!(
        "the cut-off worker exited {:.1} s after SIGTERM",
        took.as_secs_f64()
    );
    assert!(
        took < Duration::from_secs(10),
        "the worker exited {took:?} after SIGTERM"
    );
    let log = cut_off_log.join().unwrap();
    assert!(!exit.success(), "undelivered shards are a failure");
    assert!(log.contains("were not delivered"), "{log}");
}

#[test]
fn a_queued_evaluation_finishes_through_a_cut_link_from_the_copy_made_when_it_was_accepted() {
    let tmp = tempfile::tempdir().unwrap();
    let (data, run) = (tmp.path().join("data"), tmp.path().join("run"));
    // Many tasks, so that a first job is still running when the second is asked for.
    succeeds(
        Command::new(BIN)
            .args([
                "scenes", "generate", "--preset", "tiny", "--train", "1", "--test", "1",
            ])
            .args(["--tasks", "3000", "--out"])
            .arg(&data),
    );
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--steps",
            "4",
            "--checkpoint-every",
            "2",
            "--variant",
            "no-tc",
        ],
    );
    feed_until_checkpoint(&url, &data, &run, "60", "step-0000000004");
    let link = proxy::FaultProxy::start(url.trim_start_matches("http://"));
    let (_evaluator, eval_url) = evaluator(&link.url(), &data, &tmp.path().join("store"));
    let request = |checkpoint: &str, tasks: &str| {
        eval_request(&eval_url, &["--checkpoint", checkpoint, "--tasks", tasks])
    };
    let show = |job: &str| eval_show(&eval_url, job);
    let long = request("step-0000000002", "3000");
    wait_for("the first job to run", Duration::from_secs(60), || {
        show(&long)["state"] == "running"
    });
    // Queued behind the first, the second job had its checkpoint copied when it was
    // accepted; the link dies only once that copy is whole (two copies in the store).
    let second = request("step-0000000004", "10");
    let store = tmp.path().join("store/checkpoints");
    wait_for("the second job's copy", Duration::from_secs(60), || {
        std::fs::read_dir(&store)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
                    .count()
            })
            .unwrap_or(0)
            == 2
    });
    link.cut();
    // Asking while the link is dead gets a clear answer within the call deadline.
    let refused = Command::new(BIN)
        .args([
            "eval",
            "request",
            "--checkpoint",
            "latest",
            "--evaluator",
            &eval_url,
        ])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(why.contains("learner"), "{why}");
    // Both jobs finish with the link still dead: neither needs the learner any more.
    wait_for("both jobs, the link cut", Duration::from_secs(300), || {
        show(&long)["state"] == "done" && show(&second)["state"] == "done"
    });
    assert_eq!(show(&second)["episodes_done"], 10);
    link.heal();
    let after = request("latest", "5");
    wait_for(
        "a job asked for after the heal",
        Duration::from_secs(90),
        || show(&after)["state"] == "done",
    );
}
