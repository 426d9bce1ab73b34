//! Who may call what: tokens and their roles, TLS, and reflection for every client.

use super::*;

#[test]
fn with_a_token_a_call_without_it_or_with_another_is_unauthenticated() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--token", "s3cret"]);
    rt().block_on(async {
        for token in [None, Some("guess".to_string())] {
            let mut c = neonav_proto::Remote::new(&url, token.clone())
                .learner()
                .await
                .unwrap();
            let err = c.get_status(GetStatusRequest {}).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::Unauthenticated, "{token:?}: {err}");
            let err = c.push_shard(seal(1, &shard_data())).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::Unauthenticated);
        }
        let mut c = neonav_proto::Remote::new(&url, Some("s3cret".into()))
            .learner()
            .await
            .unwrap();
        let ack = c
            .push_shard(seal(1, &shard_data()))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(ack.status, AckStatus::Accepted as i32);
    });
    // The CLI takes the token from the environment too.
    let denied = Command::new(BIN)
        .args(["status", "--learner", &url])
        .env_remove("NEONAV_TOKEN")
        .output()
        .unwrap();
    assert!(!denied.status.success());
    assert!(String::from_utf8_lossy(&denied.stderr).contains("bearer token"));
    let allowed = succeeds(
        Command::new(BIN)
            .args(["status", "--json", "--learner", &url])
            .env("NEONAV_TOKEN", "s3cret"),
    );
    let s: serde_json::Value = serde_json::from_slice(&allowed.stdout).unwrap();
    assert_eq!(s["shards_accepted"], 1);
}

#[test]
fn worker_and_client_tokens_are_each_refused_outside_their_role() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--worker-token",
            "for-workers",
            "--client-token",
            "for-clients",
        ],
    );
    let client = |token: &str| {
        let remote = neonav_proto::Remote::new(&url, Some(token.into()));
        async move { remote.learner().await.unwrap() }
    };
    rt().block_on(async {
        let mut worker = client("for-workers").await;
        let ack = worker.push_shard(seal(1, &shard_data())).await.unwrap();
        assert_eq!(ack.into_inner().status, AckStatus::Accepted as i32);
        let err = worker.get_status(GetStatusRequest {}).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");
        assert!(err.message().contains("GetStatus"), "{err}");
        let err = worker
            .list_checkpoints(neonav_proto::v1::ListCheckpointsRequest {})
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");

        let mut reader = client("for-clients").await;
        let status = reader.get_status(GetStatusRequest {}).await.unwrap();
        assert_eq!(status.into_inner().shards_accepted, 1);
        let err = reader.push_shard(seal(2, &shard_data())).await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied, "{err}");

        let err = client("neither")
            .await
            .get_status(GetStatusRequest {})
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::Unauthenticated, "{err}");
    });
    // A worker process with its role's token trains the learner.
    let w = Proc(
        Command::new(BIN)
            .args([
                "worker",
                "--learner",
                &url,
                "--id",
                "w",
                "--max-shards",
                "5",
                "--data",
            ])
            .arg(&data)
            .env("NEONAV_TOKEN", "for-workers")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    assert_eq!(worker_counters(w)["accepted"], 5);
}

/// A certificate authority and a `localhost` certificate it signed: (ca, cert, key) PEM.
fn tls_files(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = CertificateParams::new(vec!["localhost".to_string()])
        .unwrap()
        .signed_by(&key, &ca)
        .unwrap();
    let paths = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, cert.pem()).unwrap();
    std::fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

#[test]
fn a_learner_serves_tls_to_clients_that_trust_its_authority() {
    let (tmp, data, run) = fixture();
    let (ca, cert, key) = tls_files(tmp.path());
    let (_learner, url) = learner(
        &data,
        &run,
        &[
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
        ],
    );
    let https = url.replace("http://127.0.0.1", "https://localhost");
    succeeds(Command::new(BIN).args([
        "status",
        "--json",
        "--learner",
        &https,
        "--tls-ca",
        ca.to_str().unwrap(),
    ]));
    let untrusted = Command::new(BIN)
        .args(["status", "--learner", &https])
        .output()
        .unwrap();
    assert!(
        !untrusted.status.success(),
        "plaintext to a TLS server must fail"
    );
    // A worker reaches it with the same authority.
    let w = Proc(
        Command::new(BIN)
            .args([
                "worker",
                "--learner",
                &https,
                "--id",
                "tls",
                "--max-shards",
                "10",
            ])
            .args(["--tls-ca", ca.to_str().unwrap(), "--data"])
            .arg(&data)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    assert_eq!(worker_counters(w)["accepted"], 10);
}

/// The services a server lists through reflection in version `$v` (`v1` or `v1alpha`).
macro_rules! reflected_services {
    ($v:ident, $url:expr) => {{
        use tonic_reflection::pb::$v::{
            ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
        };
        rt().block_on(async {
            let channel = tonic::transport::Channel::from_shared($url.to_string())
                .unwrap()
                .connect()
                .await
                .unwrap();
            let request = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::ListServices(String::new())),
            };
            let mut answers = ServerReflectionClient::new(channel)
                .server_reflection_info(tokio_stream::iter([request]))
                .await
                .unwrap()
                .into_inner();
            let answer = answers.message().await.unwrap().unwrap();
            match answer.message_response {
                Some(MessageResponse::ListServicesResponse(list)) => list
                    .service
                    .into_iter()
                    .map(|s| s.name)
                    .collect::<Vec<String>>(),
                other => panic!("not a service list: {other:?}"),
            }
        })
    }};
}

#[test]
fn reflection_answers_v1_and_v1alpha_clients_even_with_a_token() {
    let (_tmp, data, run) = fixture();
    let (_learner, url) = learner(&data, &run, &["--token", "secret"]);
    for services in [
        reflected_services!(v1, url),
        reflected_services!(v1alpha, url),
    ] {
        assert!(
            services.iter().any(|s| s == "neonav.v1.Learner"),
            "{services:?}"
        );
        assert!(
            services.iter().any(|s| s == "grpc.health.v1.Health"),
            "{services:?}"
        );
    }
}

/// The documentation's example token is refused by every service unless allowed, and
/// allowed only on loopback; a worker token reads the policy and nothing of the client's.
#[test]
fn the_example_token_is_refused_except_on_loopback_when_allowed() {
    let (tmp, data, run) = fixture();
    let start = |args: &[&str]| {
        let mut cmd = Command::new(BIN);
        cmd.args(args)
            .arg("--data")
            .arg(&data)
            .env_remove("NEONAV_TOKEN");
        cmd
    };
    let run_arg = run.to_string_lossy().into_owned();
    let store = tmp.path().join("store").to_string_lossy().into_owned();
    let learner_on = |listen: &'static str| {
        vec![
            "learner",
            "--listen",
            listen,
            "--preset",
            "tiny",
            "--run",
            run_arg.as_str(),
        ]
    };
    let evaluator_on = |listen: &'static str| {
        vec![
            "evaluator",
            "--listen",
            listen,
            "--learner",
            "http://127.0.0.1:9",
            "--store",
            store.as_str(),
        ]
    };
    for (service, base) in [
        ("learner", learner_on("127.0.0.1:0")),
        ("evaluator", evaluator_on("127.0.0.1:0")),
    ] {
        let mut args = base.clone();
        args.extend(["--token", "change-me"]);
        let refused = start(&args).output().unwrap();
        assert!(!refused.status.success(), "{service}");
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(
            err.contains("example") && err.contains("--insecure-example-token"),
            "{service}: {err}"
        );
    }
    let mut public = learner_on("0.0.0.0:0");
    public.extend(["--token", "change-me", "--insecure-example-token"]);
    let refused = start(&public).output().unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("loopback"));
    let mut worker_role = learner_on("127.0.0.1:0");
    worker_role.extend(["--worker-token", "change-me", "--insecure-example-token"]);
    let (_learner, url) = announced(start(&worker_role), "learner");
    rt().block_on(async {
        let mut c = neonav_proto::Remote::new(&url, Some("change-me".into()))
            .learner()
            .await
            .unwrap();
        let policy = c
            .get_policy(neonav_proto::v1::GetPolicyRequest { newer_than: 0 })
            .await;
        assert!(policy.is_ok(), "a worker token reads the policy");
        let err = c
            .list_checkpoints(neonav_proto::v1::ListCheckpointsRequest {})
            .await
            .unwrap_err();
        assert_eq!(err.code(), tonic::Code::PermissionDenied);
    });
}
