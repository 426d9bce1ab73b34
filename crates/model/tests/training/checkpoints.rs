//! Checkpoints: a round trip, damage refused, and a killed run resumed with its step and
//! optimiser state.

use super::*;

/// A saved checkpoint read back whole, then damaged (refused, the file named), skipped by
/// the newest-valid search, pruned around and saved again: one test, since each step acts
/// on the checkpoints the steps before left.
#[test]
fn checkpoints_round_trip_and_reject_damage() {
    let dev = Device::flex().autodiff();
    let root = tempfile::tempdir().unwrap();
    let mut trainer = tiny_trainer(&dev);
    trainer.step = 42;
    let dir = checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    assert!(dir.ends_with("step-0000000042"));
    let (restored, meta) = checkpoint::load_trainer(&dir, &dev).unwrap();
    assert_eq!(meta.step, 42);
    assert_eq!(restored.step, 42);
    let tensors = |m: &neonav_model::NeoNav| {
        let bytes = checkpoint::weights_bytes(m, Path::new("x")).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut out: Vec<(String, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.data().to_vec()))
            .collect();
        out.sort();
        out
    };
    let (a, b) = (tensors(&restored.model), tensors(&trainer.model));
    let names: Vec<&String> = a.iter().map(|(n, _)| n).collect();
    assert!(
        names.iter().any(|n| n.ends_with(".u")) && names.iter().any(|n| n.ends_with(".v")),
        "{names:?}"
    );
    let differing: Vec<&String> = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x != y)
        .map(|(x, _)| &x.0)
        .collect();
    assert!(
        differing.is_empty() && a.len() == b.len(),
        "weights differ after a round trip: {differing:?}"
    );

    // A truncated weights file and an altered optimiser file are refused, naming the file.
    let w = dir.join(WEIGHTS);
    let original = std::fs::read(&w).unwrap();
    std::fs::write(&w, &original[..original.len() - 100]).unwrap();
    let err = checkpoint::load_model(&dir, &dev).unwrap_err().to_string();
    assert!(err.contains(WEIGHTS) && err.contains("truncated"), "{err}");
    std::fs::write(&w, &original).unwrap();
    let o = dir.join(OPTIMIZER);
    let mut data = std::fs::read(&o).unwrap();
    let mid = data.len() / 2;
    data[mid] ^= 0xff;
    std::fs::write(&o, &data).unwrap();
    let err = checkpoint::load_trainer(&dir, &dev)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains(OPTIMIZER) && err.contains("sha256"), "{err}");
    // The newest valid checkpoint skips the damaged one.
    trainer.step = 7;
    checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    let (newest, _) = checkpoint::latest_valid(root.path()).unwrap().unwrap();
    assert!(newest.ends_with("step-0000000007"));
    // Pruning to one keeps the newest by step (42, damaged) and never the newest valid
    // one (7) away; it also clears what crashed writes left (a temporary directory, a
    // checkpoint set aside).
    for left in [".step-0000000011.tmp", ".step-0000000007.old"] {
        std::fs::create_dir_all(root.path().join(left)).unwrap();
    }
    checkpoint::prune(root.path(), 1).unwrap();
    let names = || {
        let mut names: Vec<String> = std::fs::read_dir(root.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    };
    assert_eq!(names(), vec!["step-0000000007", "step-0000000042"]);
    // Saving a step again replaces it whole: the damaged one verifies once rewritten.
    trainer.step = 42;
    checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap();
    checkpoint::verify(&dir).unwrap();
    checkpoint::prune(root.path(), 1).unwrap();
    assert_eq!(names(), vec!["step-0000000042"]);
}

#[test]
fn a_killed_run_resumes_with_its_step_and_optimiser_state() {
    let (_data, run, mut o) = tiny_run(20);
    let dev = Device::flex().autodiff();
    o.steps = 4;
    o.checkpoint_every = 2;
    o.eval_every = 4;
    o.eval_tasks = 5;
    o.recipe.rollout.segments = 2;
    o.recipe.rollout.segment_len = 4;
    let first = train(&o, &dev, |_| {}).unwrap();
    assert_eq!(first.step, 4);
    // Without --resume an existing run is not overwritten.
    let err = train(&o, &dev, |_| {}).err().expect("refused").to_string();
    assert!(err.contains("--resume"), "{err}");
    o.resume = true;
    o.steps = 6;
    let mut steps = Vec::new();
    let resumed = train(&o, &dev, |p| steps.push(p.step)).unwrap();
    assert_eq!(steps, vec![5, 6], "the step counter continues");
    assert_eq!(resumed.step, 6);
    let (_, meta) = checkpoint::latest_valid(&checkpoints_dir(run.path()))
        .unwrap()
        .unwrap();
    assert_eq!(meta.step, 6);
    // The optimiser state came back whole: it serialises to as many bytes as were written,
    // give or take alignment padding (the record's entry order is not fixed), where a fresh
    // optimiser writes almost none.
    let step4 = checkpoints_dir(run.path()).join("step-0000000004");
    let (restored, _) = checkpoint::load_trainer(&step4, &dev).unwrap();
    let written = std::fs::read(step4.join(OPTIMIZER)).unwrap();
    assert!(
        written.len() > 1000,
        "per-parameter RMSprop state is stored"
    );
    let fresh = neonav_model::training::trainer::rmsprop(&OptimConfig::default())
        .into_bytes()
        .unwrap()
        .len();
    let restored_len = restored.optim.into_bytes().unwrap().len() as f64;
    assert!(
        (restored_len - written.len() as f64).abs() < 0.01 * written.len() as f64,
        "{restored_len} vs {}",
        written.len()
    );
    assert!(
        fresh < written.len() / 10,
        "fresh {fresh} vs restored {}",
        written.len()
    );
    let lines = std::fs::read_to_string(run.path().join("metrics.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 6);
}

/// The mean of two checkpoints: every float weight the mean of theirs, the later one's
/// step, the sources listed, weights only; another network, or one source, is refused.
#[test]
fn checkpoints_average_into_one_that_loads() {
    let dev = Device::flex().autodiff();
    let root = tempfile::tempdir().unwrap();
    let mut sources = Vec::new();
    let mut weights = Vec::new();
    for step in [10, 20] {
        let mut trainer = tiny_trainer(&dev);
        trainer.step = step;
        sources
            .push(checkpoint::save(root.path(), &trainer, "tiny", serde_json::json!({})).unwrap());
        weights.push(checkpoint::weights_bytes(&trainer.model, Path::new("x")).unwrap());
    }
    let out = root.path().join("mean");
    neonav_model::averaging::average_weights(&sources, &out, &dev).unwrap();
    let (model, meta) = checkpoint::load_model(&out, &dev).unwrap();
    assert_eq!(meta.step, 20);
    assert_eq!(meta.extra["averaged_from"].as_array().unwrap().len(), 2);
    let mean = checkpoint::weights_bytes(&model, Path::new("x")).unwrap();
    let parse = |bytes| safetensors::SafeTensors::deserialize(bytes).unwrap();
    let floats = |data: &[u8]| -> Vec<f32> {
        data.chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let (a, b, m) = (parse(&weights[0]), parse(&weights[1]), parse(&mean));
    let mut averaged = 0;
    for (name, tensor) in m.tensors() {
        if tensor.dtype() != safetensors::Dtype::F32 {
            continue;
        }
        let (x, y) = (a.tensor(&name).unwrap(), b.tensor(&name).unwrap());
        let expected: Vec<f32> = floats(x.data())
            .iter()
            .zip(floats(y.data()))
            .map(|(p, q)| ((*p as f64 + q as f64) / 2.0) as f32)
            .collect();
        assert_eq!(floats(tensor.data()), expected, "{name}");
        if x.data() != y.data() {
            averaged += 1;
        }
    }
    assert!(
        averaged > 3,
        "the two sources differ, so the mean is new: {averaged}"
    );
    let err = checkpoint::load_trainer(&out, &dev)
        .err()
        .expect("weights only")
        .to_string();
    assert!(err.contains("--init-from"), "{err}");

    let err = neonav_model::averaging::average_weights(&sources, &out, &dev).unwrap_err();
    assert!(err.to_string().contains("already exists"), "{err}");
    let err =
        neonav_model::averaging::average_weights(&sources[..1], &root.path().join("one"), &dev)
            .unwrap_err();
    assert!(err.to_string().contains("at least two"), "{err}");
    let mut network = NetworkConfig::preset("tiny").unwrap();
    network.variant = neonav_model::config::Variant::NoVg;
    let mut other = Trainer::new(
        network,
        LossConfig::reference(),
        OptimConfig::default(),
        &dev,
    )
    .unwrap();
    other.step = 30;
    let other_root = tempfile::tempdir().unwrap();
    let other_dir =
        checkpoint::save(other_root.path(), &other, "tiny", serde_json::json!({})).unwrap();
    let err = neonav_model::averaging::average_weights(
        &[sources[0].clone(), other_dir],
        &root.path().join("mixed"),
        &dev,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("another network") && err.contains("variant"),
        "{err}"
    );
    assert!(!root.path().join("mixed").exists());
}
