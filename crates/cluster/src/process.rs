//! Child processes of the neonav binary, each with its log, stopped when let go: SIGTERM,
//! 20 s to finish (a learner writes its final checkpoint then), and a kill after that. A
//! supervisor that fails half-way therefore never leaves a process behind.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::error::{ClusterError, Result};

/// How long a stopped service has to finish on its own before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(20);

/// A running child process, stopped when dropped.
pub struct Service {
    name: String,
    log: PathBuf,
    child: Child,
    /// Where it listens, for those that announce it ("... listening on ADDR").
    addr: Option<String>,
}

impl Service {
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn log(&self) -> &Path {
        &self.log
    }

    /// `http://ADDR` of a service that announced where it listens.
    pub fn url(&self) -> Option<String> {
        self.addr.as_ref().map(|a| format!("http://{a}"))
    }

    /// Its exit, if it has exited: an error naming it and its log.
    pub fn check_running(&mut self) -> Result<()> {
        match self.child.try_wait() {
            Ok(Some(status)) => Err(ClusterError::Exited {
                name: self.name.clone(),
                status,
                log: self.log.clone(),
            }),
            _ => Ok(()),
        }
    }

    /// SIGTERM, then the grace period, then a kill; its exit status where it had one.
    pub fn stop(&mut self) -> Option<ExitStatus> {
        if let Ok(Some(status)) = self.child.try_wait() {
            return Some(status);
        }
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + STOP_GRACE;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        tracing::warn!(service = %self.name, "did not stop on SIGTERM; killing it");
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Starts services from one binary, each with its log in one directory and one token.
pub struct Launcher {
    pub exe: PathBuf,
    pub logs: PathBuf,
    pub token: Option<String>,
}

impl Launcher {
    /// The running binary's services, logging into `logs` (created).
    pub fn current(logs: &Path, token: Option<String>) -> Result<Launcher> {
        let exe = std::env::current_exe().map_err(|source| ClusterError::Spawn {
            name: "neonav binary (its path)".into(),
            source,
        })?;
        std::fs::create_dir_all(logs).map_err(|source| ClusterError::Io {
            path: logs.to_path_buf(),
            source,
        })?;
        Ok(Launcher {
            exe,
            logs: logs.to_path_buf(),
            token,
        })
    }

    /// Starts `BINARY ARGS` as `name`, its stderr in `logs/<name>.log`; with `announces`,
    /// waits for its "... listening on ADDR" line.
    pub fn start(&self, name: &str, args: &[String], announces: bool) -> Result<Service> {
        let log = self.logs.join(format!("{name}.log"));
        let log_file = File::create(&log).map_err(|source| ClusterError::Io {
            path: log.clone(),
            source,
        })?;
        let child = Command::new(&self.exe)
            .args(args)
            .envs(self.token.as_deref().map(|t| ("NEONAV_TOKEN", t)))
            .stdout(if announces {
                Stdio::piped()
            } else {
                Stdio::null()
            })
            .stderr(log_file)
            .spawn()
            .map_err(|source| ClusterError::Spawn {
                name: name.into(),
                source,
            })?;
        let mut service = Service {
            name: name.into(),
            log,
            child,
            addr: None,
        };
        if announces {
            let mut line = String::new();
            if let Some(stdout) = service.child.stdout.take() {
                let _ = BufReader::new(stdout).read_line(&mut line);
            }
            match line.trim().split_once(" listening on ") {
                Some((_, addr)) => service.addr = Some(addr.to_string()),
                None => {
                    return Err(ClusterError::NotStarted {
                        name: name.into(),
                        log: service.log.clone(),
                    });
                }
            }
        }
        Ok(service)
    }

    /// Runs `BINARY ARGS` to its end, with the terminal's output: for a step that must be
    /// done before the services start (generating the benchmark).
    pub fn run_to_end(&self, what: &str, args: &[String]) -> Result<()> {
        let status = Command::new(&self.exe)
            .args(args)
            .status()
            .map_err(|source| ClusterError::Spawn {
                name: what.into(),
                source,
            })?;
        if status.success() {
            Ok(())
        } else {
            Err(ClusterError::Invalid(format!("{what} failed ({status})")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shell(dir: &Path) -> Launcher {
        Launcher {
            exe: "/bin/sh".into(),
            logs: dir.to_path_buf(),
            token: Some("secret".into()),
        }
    }

    fn args(script: &str) -> Vec<String> {
        vec!["-c".into(), script.into()]
    }

    #[test]
    fn a_service_that_announces_itself_is_reachable_by_url_and_stopped_when_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let mut service = shell(dir.path())
            .start(
                "learner",
                // The log line comes first: the service is stopped as soon as it announced itself.
                &args("echo \"token $NEONAV_TOKEN\" >&2; echo \"learner listening on 127.0.0.1:7\"; exec sleep 60"),
                true,
            )
            .unwrap();
        assert_eq!(service.url().as_deref(), Some("http://127.0.0.1:7"));
        service.check_running().unwrap();
        let started = Instant::now();
        let status = service.stop().expect("it exited");
        assert!(!status.success(), "ended by SIGTERM: {status:?}");
        assert!(started.elapsed() < STOP_GRACE, "SIGTERM was enough");
        let log = std::fs::read_to_string(dir.path().join("learner.log")).unwrap();
        assert_eq!(
            log.trim(),
            "token secret",
            "its stderr is its log, with the token"
        );
    }

    #[test]
    fn a_service_that_does_not_announce_itself_is_an_error_naming_its_log() {
        let dir = tempfile::tempdir().unwrap();
        let err = shell(dir.path())
            .start("evaluator", &args("echo 'no such flag' >&2; exit 2"), true)
            .err()
            .expect("an error");
        match &err {
            ClusterError::NotStarted { name, log } => {
                assert_eq!(name, "evaluator");
                assert_eq!(log, &dir.path().join("evaluator.log"));
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn a_service_that_exits_is_reported_with_its_status() {
        let dir = tempfile::tempdir().unwrap();
        let mut service = shell(dir.path())
            .start("worker-1", &args("exit 3"), false)
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match service.check_running() {
                Err(ClusterError::Exited { name, status, .. }) => {
                    assert_eq!(name, "worker-1");
                    assert_eq!(status.code(), Some(3));
                    break;
                }
                Err(other) => panic!("{other}"),
                Ok(()) => assert!(Instant::now() < deadline, "still running"),
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn a_step_that_fails_names_itself() {
        let dir = tempfile::tempdir().unwrap();
        let err = shell(dir.path())
            .run_to_end("generating the benchmark", &args("exit 1"))
            .unwrap_err();
        assert!(
            err.to_string()
                .starts_with("generating the benchmark failed"),
            "{err}"
        );
    }
}
