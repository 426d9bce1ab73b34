//! The intake benchmark on a tiny dataset: every pass of every shard reaches the learner
//! (it checks its own count) and the sink, and the report's figures are consistent.

use neonav_cluster::intake::{IntakeSpec, make_shards, measure_intake};

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap()
}

#[test]
fn the_intake_benchmark_moves_every_shard_three_ways_and_reports_consistent_ratios() {
    let tmp = tempfile::tempdir().unwrap();
    neonav_env::testing::tiny_dataset(tmp.path(), 4).unwrap();
    let spec = IntakeSpec {
        data: tmp.path().to_path_buf(),
        streams: 2,
        shards_per_stream: 12,
        preset: neonav_model::Preset::Tiny,
        rounds: 3,
    };
    let r = runtime().block_on(measure_intake(&spec)).unwrap();
    assert_eq!(r.rounds, 3);
    assert_eq!(r.ratio_to_bare_tonic_per_round.len(), 3, "{r:?}");
    assert!(
        r.ratio_to_bare_tonic_per_round
            .iter()
            .all(|x| x.is_finite() && *x > 0.0),
        "{r:?}"
    );
    assert_eq!(r.shards, 24);
    assert_eq!(r.workers, 2);
    let one_stream: usize = make_shards(tmp.path(), 12)
        .unwrap()
        .iter()
        .map(prost::Message::encoded_len)
        .sum();
    assert!(
        r.bytes > 2 * one_stream,
        "the sealed shards carry their payloads and envelopes: {} bytes",
        r.bytes
    );
    for figure in [
        r.ingest_mb_per_s,
        r.cold_ingest_mb_per_s,
        r.bare_tonic_mb_per_s,
        r.raw_tcp_mb_per_s,
    ] {
        assert!(figure.is_finite() && figure > 0.0, "{r:?}");
    }
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(
        close(r.ratio, r.ingest_mb_per_s / r.raw_tcp_mb_per_s),
        "{r:?}"
    );
    assert!(
        close(
            r.ratio_to_bare_tonic,
            r.ingest_mb_per_s / r.bare_tonic_mb_per_s
        ),
        "{r:?}"
    );
    assert!(
        close(
            r.cold_ratio_to_bare_tonic,
            r.cold_ingest_mb_per_s / r.bare_tonic_mb_per_s
        ),
        "{r:?}"
    );
    let mb = r.bytes as f64 / 1e6;
    assert!(
        close(r.ingest_shards_per_s / 24.0, r.ingest_mb_per_s / mb),
        "{r:?}"
    );
}

#[test]
fn an_empty_benchmark_is_refused_naming_the_flags() {
    let spec = IntakeSpec {
        data: "/nonexistent".into(),
        streams: 0,
        shards_per_stream: 12,
        preset: neonav_model::Preset::Tiny,
        rounds: 5,
    };
    let err = runtime().block_on(measure_intake(&spec)).unwrap_err();
    assert!(err.to_string().contains("--workers"), "{err}");
}
