//! Malformed shards answered with INVALID_ARGUMENT naming the field, counted in the
//! metrics, while training goes on.

use super::*;

/// Every malformed shard, one after another, against one learner that must name the
/// field each time and keep training after them all; one test, so that the learner and
/// its trainer are the same throughout.
#[test]
fn malformed_shards_get_invalid_argument_naming_the_field_and_training_goes_on() {
    let (_tmp, data, run) = fixture();
    let metrics_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let metrics_addr = format!("127.0.0.1:{metrics_port}");
    let (_learner, url) = learner(&data, &run, &["--metrics-listen", &metrics_addr]);
    let mut cases: Vec<(&str, Shard)> = Vec::new();
    let mut d = shard_data();
    d.observations[0].depth_mm = vec![0u8; 100].into();
    cases.push(("payload.observations[0].depth_mm", seal(1, &d)));
    let mut d = shard_data();
    d.steps[0].label = 9;
    cases.push(("payload.steps[0].label", seal(2, &d)));
    let mut d = shard_data();
    d.max_depth_m = f32::NAN;
    cases.push(("payload.max_depth_m", seal(3, &d)));
    let mut d = shard_data();
    d.steps[0].panorama = vec![0, 0, 7, 0];
    cases.push(("payload.steps[0].panorama[2]", seal(4, &d)));
    let mut s = seal(5, &shard_data());
    s.payload_crc32c = s.payload_crc32c.map(|c| c ^ 1);
    cases.push(("payload_crc32c", s));
    let mut d = shard_data();
    d.observations = vec![d.observations[0].clone(); 8];
    d.scene = "x".repeat(17 << 20);
    cases.push(("payload", seal(6, &d)));

    rt().block_on(async {
        let mut client = neonav_proto::Remote::new(&url, None)
            .learner()
            .await
            .unwrap();
        for (field, shard) in &cases {
            let err = client.push_shard(shard.clone()).await.unwrap_err();
            assert_eq!(err.code(), tonic::Code::InvalidArgument, "{field}: {err}");
            assert!(
                err.message().starts_with(field),
                "{field}: {}",
                err.message()
            );
        }
        // The same over the stream: acks say REJECTED, the stream stays open and a good
        // shard after them is accepted.
        let mut shards: Vec<Shard> = cases.iter().map(|(_, s)| s.clone()).collect();
        shards.push(seal(100, &shard_data()));
        let mut acks = client
            .push_shards(tokio_stream::iter(shards))
            .await
            .unwrap()
            .into_inner();
        for (field, _) in &cases {
            let ack = acks.message().await.unwrap().unwrap();
            assert_eq!(ack.status, AckStatus::Rejected as i32);
            assert_eq!(ack.code, tonic::Code::InvalidArgument as i32);
            assert_eq!(&ack.field, field);
        }
        let ack = acks.message().await.unwrap().unwrap();
        assert_eq!(ack.status, AckStatus::Accepted as i32, "{ack:?}");
        // A resend is recognised.
        let again = client
            .push_shard(seal(100, &shard_data()))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(again.status, AckStatus::Duplicate as i32);
        for seq in 101..120 {
            client.push_shard(seal(seq, &shard_data())).await.unwrap();
        }
    });
    wait_for(
        "training on the good shards",
        Duration::from_secs(60),
        || status(&url).step > 0,
    );
    let s = status(&url);
    assert_eq!(s.shards_rejected, 2 * cases.len() as u64);
    assert_eq!(s.shards_accepted, 20);
    assert_eq!(s.shards_duplicate, 1);
    // The same counts for Prometheus.
    let want = format!(
        "neonav_learner_shards_total{{outcome=\"rejected\"}} {}",
        2 * cases.len()
    );
    wait_for("the metrics", Duration::from_secs(10), || {
        scrape(&metrics_addr).contains(&want)
    });
    assert!(scrape(&metrics_addr).contains("neonav_learner_updates_total"));
}

/// GET /metrics over a plain socket.
fn scrape(addr: &str) -> String {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect(addr) else {
        return String::new();
    };
    let _ = write!(
        s,
        "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    );
    let mut body = String::new();
    let _ = s.read_to_string(&mut body);
    body
}
