//! The wgpu backend held to the flex backend's numbers, and the binary run on it.
//!
//! Built only with `--features wgpu` (`required-features`), and run by CI on Mesa's lavapipe,
//! a software Vulkan device: slow, but the same code path as a GPU. Every comparison starts
//! both devices from one set of weights and one batch (and, for the generative module, one
//! draw of its latent noise), made on flex and copied to wgpu.
//!
//! Tolerances: the two backends add in different orders (tiled matrix products, parallel
//! reductions), so f32 results differ in their last bits and the differences grow through
//! the layers. Outputs, loss terms and gradients are held to a relative error of
//! `RELATIVE` in the L2 norm of each tensor (‖wgpu − flex‖ ≤ RELATIVE · ‖flex‖ + ABSOLUTE).
//! After one RMSprop step every weight is held to `STEP_ABSOLUTE`: a gradient entry near
//! zero is divided by its own root mean square, so where the two backends' entries sit
//! within rounding of zero their steps can differ by up to twice the learning rate.

use std::path::Path;
use std::process::{Command, Output};

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use neonav_model::checkpoint;
use neonav_model::network::Outputs;
use neonav_model::training::batch::{Batch, random_batch, random_batch_of_images};
use neonav_model::training::loss::loss;
use neonav_model::training::trainer::{LatentNoise, OptimConfig, Trainer, forward_batch_with};
use neonav_model::{LossConfig, NeoNav, NetworkConfig, Recipe, Variant};

const RELATIVE: f64 = 1e-3;
/// Gradients pass back through every LeakyReLU, whose slope flips where the two backends'
/// pre-activations sit on either side of zero, and sum over the batch in the largest
/// reductions of the pass: measured at most 0.9% (the `paper` preset) on lavapipe, where
/// the outputs differ by at most 6e-6.
const RELATIVE_GRADIENT: f64 = 3e-2;
const ABSOLUTE: f64 = 1e-5;
const BATCH: usize = 4;

fn wgpu() -> Device {
    neonav_model::device::wgpu().expect("a wgpu adapter (CI installs mesa-vulkan-drivers)")
}

fn recipe(name: &str) -> Recipe {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../recipes")
        .join(name);
    Recipe::load(&path).expect("the repository's recipe loads")
}

/// Every preset with its default variant (the generative module), the presets again
/// without it, and the networks of the recipes that ship: the pooled grid with the
/// comparison fusion, with and without the recurrent state, and the value head.
fn networks() -> Vec<(String, NetworkConfig, LossConfig)> {
    let mut all = Vec::new();
    for preset in ["tiny", "tiny-pooled", "small", "pooled", "paper"] {
        let cfg = NetworkConfig::preset(preset).expect("a preset");
        let no_vg = NetworkConfig {
            variant: Variant::NoVg,
            ..cfg.clone()
        };
        all.push((preset.to_string(), cfg, LossConfig::reference()));
        all.push((format!("{preset}, no-vg"), no_vg, LossConfig::reference()));
    }
    for name in ["transfer.json", "memory.json", "memory-actor-critic.json"] {
        let r = recipe(name);
        // The actor-critic term reads a batch of segments, which a batch of rows moved
        // between devices is not; the value head's output is still compared.
        let loss = LossConfig {
            actor_critic: None,
            ..r.loss_config().expect("the recipe's loss")
        };
        all.push((format!("recipes/{name}"), r.network(), loss));
    }
    all
}

/// A batch on flex for `model`: images for a CNN, the cached inputs for a pooled grid.
fn batch_for(cfg: &NetworkConfig, model: &NeoNav, device: &Device) -> Batch {
    match cfg.pooled() {
        Some(_) => random_batch_of_images(model.phi.frozen_width(), 1, BATCH, device),
        None => random_batch(cfg, BATCH, device),
    }
}

fn values(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 values")
}

/// ‖a − b‖ against `RELATIVE` · ‖b‖ + `ABSOLUTE`, naming `what` when it fails.
fn assert_close(what: &str, a: &[f32], b: &[f32]) {
    assert_within(what, a, b, RELATIVE);
}

/// ‖a − b‖ against `relative` · ‖b‖ + `ABSOLUTE`; prints the relative error (seen with
/// `--nocapture`), naming `what` when it is too large.
fn assert_within(what: &str, a: &[f32], b: &[f32], relative: f64) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    let diff: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum::<f64>().sqrt();
    assert!(
        a.iter().all(|x| x.is_finite()),
        "{what}: wgpu gave a value that is not finite"
    );
    eprintln!(
        "{what}: relative difference {:.2e}",
        diff / norm.max(f64::MIN_POSITIVE)
    );
    assert!(
        diff <= relative * norm + ABSOLUTE,
        "{what}: wgpu differs from flex by {diff:.3e} in L2 (flex's norm {norm:.3e}, allowed {:.3e})",
        relative * norm + ABSOLUTE
    );
}

/// Every output head the network has, by name.
fn heads(out: &Outputs) -> Vec<(&'static str, Tensor<2>)> {
    let mut all = vec![("logits", out.logits.clone())];
    let optional = [
        ("collision", &out.collision),
        ("target_check", &out.target_check),
        ("neo", &out.neo),
        ("mu_q", &out.mu_q),
        ("s_q", &out.s_q),
        ("neo_prior", &out.neo_prior),
        ("memory", &out.memory),
        ("value", &out.value),
    ];
    all.extend(
        optional
            .into_iter()
            .filter_map(|(name, t)| t.clone().map(|t| (name, t))),
    );
    all
}

/// Each parameter's gradient (zeros where it has none), in the module's visiting order.
struct Gradients<'a> {
    grads: &'a GradientsParams,
    all: Vec<Vec<f32>>,
}

impl ModuleVisitor for Gradients<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let values = match self.grads.get::<D>(param.id) {
            Some(g) => g.into_data().try_to_vec::<f32>().expect("f32 gradient"),
            None => vec![0.0; param.val().shape().num_elements()],
        };

        self.all.push(values);
    }
}

/// Each float parameter's values, in the module's visiting order.
struct Weights(Vec<Vec<f32>>);

impl ModuleVisitor for Weights {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(
            param
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 weights"),
        );
    }
}

fn weights(model: &NeoNav) -> Vec<Vec<f32>> {
    let mut w = Weights(Vec::new());
    model.visit(&mut w);
    w.0
}

/// A model on wgpu holding `model`'s weights (through the safetensors a checkpoint holds).
fn copied_to(model: &NeoNav, cfg: &NetworkConfig, device: &Device) -> NeoNav {
    let origin = Path::new("flex weights");
    let bytes = checkpoint::weights_bytes(model, origin).expect("weights serialise");
    checkpoint::model_from_weights(cfg, bytes, device, origin).expect("weights load on wgpu")
}

/// What one batch gives on one device, as plain numbers.
struct Pass {
    /// Each output head's values, by name.
    outputs: Vec<(&'static str, Vec<f32>)>,
    loss_terms: Vec<f32>,
    /// Each parameter's gradient, in the module's visiting order.
    gradients: Vec<Vec<f32>>,
}

/// The forward pass, the loss and every parameter's gradient of one batch.
fn forward_and_backward(
    model: &NeoNav,
    loss_config: &LossConfig,
    batch: &Batch,
    noise: LatentNoise,
) -> Pass {
    let (out, next) = forward_batch_with(model, batch, noise);
    let next = next.map(Tensor::detach);
    let (total, terms) =
        loss(loss_config, &out, next, &batch.labels, batch.layout()).expect("the loss forms");
    let outputs = heads(&out)
        .into_iter()
        .map(|(name, t)| (name, values(t)))
        .collect();
    let terms = serde_json::to_value(terms).expect("loss terms serialise");
    let terms: Vec<f32> = terms
        .as_object()
        .expect("loss terms are an object")
        .values()
        .filter_map(|v| v.as_f64().map(|x| x as f32))
        .collect();
    let grads = GradientsParams::from_grads(total.backward(), model);
    let mut visitor = Gradients {
        grads: &grads,
        all: Vec::new(),
    };
    model.visit(&mut visitor);
    Pass {
        outputs,
        loss_terms: terms,
        gradients: visitor.all,
    }
}

#[test]
fn each_networks_forward_and_backward_on_wgpu_match_flex() {
    let flex = Device::flex().autodiff();
    let gpu = wgpu().autodiff();
    for (name, cfg, loss_config) in networks() {
        let mut model = cfg.init(&flex).expect("the network builds on flex");
        model.power_iteration();
        let batch = batch_for(&cfg, &model, &flex);
        let noise = LatentNoise::draw(BATCH, model.feature, &flex);
        let on_gpu = copied_to(&model, &cfg, &gpu);
        let gpu_batch = batch.to_device(&gpu).expect("the batch moves");
        let expected = forward_and_backward(&model, &loss_config, &batch, noise.clone());
        let got = forward_and_backward(&on_gpu, &loss_config, &gpu_batch, noise.to_device(&gpu));
        assert_eq!(
            got.outputs.len(),
            expected.outputs.len(),
            "{name}: the same heads"
        );
        for ((head, a), (_, b)) in got.outputs.iter().zip(&expected.outputs) {
            assert_close(&format!("{name}: output {head}"), a, b);
        }
        assert_close(
            &format!("{name}: loss terms"),
            &got.loss_terms,
            &expected.loss_terms,
        );
        assert_eq!(
            got.gradients.len(),
            expected.gradients.len(),
            "{name}: the same parameters"
        );
        let any_gradient = expected.gradients.iter().flatten().any(|g| *g != 0.0);
        assert!(any_gradient, "{name}: the loss reaches no parameter");
        for (i, (a, b)) in got.gradients.iter().zip(&expected.gradients).enumerate() {
            assert_within(
                &format!("{name}: gradient of parameter {i}"),
                a,
                b,
                RELATIVE_GRADIENT,
            );
        }
    }
}

/// One update, weights and optimiser state, on each device, from one starting point.
fn trainers(cfg: &NetworkConfig, loss_config: &LossConfig) -> (Trainer, Trainer, Batch) {
    let flex = Device::flex().autodiff();
    let gpu = wgpu().autodiff();
    let optim = OptimConfig::default();
    let on_flex = Trainer::seeded(cfg.clone(), loss_config.clone(), optim, &flex, 7)
        .expect("a trainer on flex");
    let mut on_gpu =
        Trainer::new(cfg.clone(), loss_config.clone(), optim, &gpu).expect("a trainer on wgpu");
    on_gpu.model = copied_to(&on_flex.model, cfg, &gpu);
    let batch = batch_for(cfg, &on_flex.model, &flex);
    (on_flex, on_gpu, batch)
}

/// Half of what a step can differ by where a gradient entry is within rounding of zero:
/// RMSprop's first step moves each weight by lr · g / (√((1 − α) g²) + ε), at most
/// lr / √(1 − α), whichever sign rounding gives g.
fn step_tolerance(optim: &OptimConfig) -> f64 {
    2.0 * optim.learning_rate / (1.0 - optim.alpha).sqrt()
}

#[test]
fn one_rmsprop_step_and_its_checkpoint_on_wgpu_equal_flexs() {
    // The networks without the generative module: the trainer draws its latent noise from
    // the device's own generator, which no two backends share.
    let shipped = recipe("transfer.json");
    let memory = recipe("memory.json");
    for (name, cfg, loss_config) in [
        (
            "tiny, no-vg",
            NetworkConfig {
                variant: Variant::NoVg,
                ..NetworkConfig::preset("tiny").expect("a preset")
            },
            LossConfig::reference(),
        ),
        (
            "recipes/transfer.json",
            shipped.network(),
            shipped.loss_config().expect("a loss"),
        ),
        (
            "recipes/memory.json",
            memory.network(),
            memory.loss_config().expect("a loss"),
        ),
    ] {
        let (mut on_flex, mut on_gpu, batch) = trainers(&cfg, &loss_config);
        let gpu = on_gpu.device.clone();
        let before = weights(&on_flex.model);
        let flex_stats = on_flex.update(&batch).expect("a step on flex");
        let gpu_stats = on_gpu
            .update(&batch.to_device(&gpu).expect("the batch moves"))
            .expect("a step on wgpu");
        let relative = (gpu_stats.grad_norm - flex_stats.grad_norm).abs() / flex_stats.grad_norm;
        assert!(
            relative <= RELATIVE,
            "{name}: gradient norm {} on wgpu against {} on flex",
            gpu_stats.grad_norm,
            flex_stats.grad_norm
        );
        let tolerance = step_tolerance(&on_flex.optim_config);
        let after_flex = weights(&on_flex.model);
        let after_gpu = weights(&on_gpu.model);
        let mut moved = 0usize;
        for (i, ((a, b), w0)) in after_gpu.iter().zip(&after_flex).zip(&before).enumerate() {
            for ((x, y), w) in a.iter().zip(b).zip(w0) {
                assert!(
                    f64::from((x - y).abs()) <= tolerance,
                    "{name}: parameter {i} is {x} after the step on wgpu, {y} on flex"
                );
                moved += usize::from(y != w);
            }
        }
        assert!(moved > 0, "{name}: the step moved no weight");

        // Saved on wgpu, loaded on flex: the very weights and optimiser state.
        let dir = tempfile::tempdir().expect("a temporary directory");
        let saved = checkpoint::save(dir.path(), &on_gpu, "wgpu", serde_json::json!({}))
            .expect("a checkpoint from wgpu");
        let (loaded, meta) =
            checkpoint::load_trainer(&saved, &Device::flex().autodiff()).expect("loads on flex");
        assert_eq!(meta.step, 1, "{name}: the checkpoint's step");
        assert_eq!(
            weights(&loaded.model),
            after_gpu,
            "{name}: the weights saved on wgpu and loaded on flex"
        );
        // The optimiser state came along: a second step from the reloaded state on flex
        // lands where flex's own second step does (a fresh RMSprop state would take a first
        // step's size instead), within the same tolerance.
        let mut reloaded = loaded;
        reloaded
            .update(&batch)
            .expect("a second step from the checkpoint");
        on_flex.update(&batch).expect("a second step on flex");
        for (i, (a, b)) in weights(&reloaded.model)
            .iter()
            .zip(&weights(&on_flex.model))
            .enumerate()
        {
            for (x, y) in a.iter().zip(b) {
                assert!(
                    f64::from((x - y).abs()) <= 2.0 * tolerance,
                    "{name}: parameter {i} after a second step: {x} from the wgpu checkpoint, {y} on flex"
                );
            }
        }
    }
}

fn neonav(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_neonav"));
    command.args(args).env("NEONAV_LOG", "warn");
    for (k, v) in envs {
        command.env(k, v);
    }
    command.output().expect("the neonav binary runs")
}

fn ok(args: &[&str]) -> String {
    ok_with(args, &[])
}

fn ok_with(args: &[&str], envs: &[(&str, &str)]) -> String {
    let out = neonav(args, envs);
    assert!(
        out.status.success(),
        "neonav {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn tiny_benchmark(dir: &Path) -> String {
    let data = dir.join("bench");
    let d = data.to_str().expect("a utf-8 path");
    ok(&[
        "scenes", "generate", "--out", d, "--preset", "tiny", "--train", "2", "--test", "1",
        "--tasks", "20",
    ]);
    d.to_string()
}

#[test]
fn train_on_wgpu_makes_a_checkpoint_that_evaluates_on_the_cpu() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let data = tiny_benchmark(dir.path());
    let out = dir.path().join("run");
    let o = out.to_str().expect("a utf-8 path");
    ok(&[
        "train", "--data", &data, "--out", o, "--preset", "tiny", "--steps", "3", "--device",
        "wgpu",
    ]);
    let checkpoint = out.join("checkpoints").join(checkpoint::dir_name(3));
    let meta = checkpoint::verify(&checkpoint).expect("a valid checkpoint after 3 updates");
    assert_eq!(meta.step, 3);
    let eval = ok(&[
        "eval",
        "--checkpoint",
        checkpoint.to_str().expect("a utf-8 path"),
        "--data",
        &data,
        "--tasks",
        "5",
        "--json",
    ]);
    let report: serde_json::Value = serde_json::from_str(&eval).expect("an evaluation as JSON");
    assert_eq!(report["episodes"], 5, "{report}");
    assert!((0.0..=1.0).contains(&report["success"].as_f64().expect("an SR")));
}

#[test]
fn cluster_local_trains_on_wgpu() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let data = tiny_benchmark(dir.path());
    let run = dir.path().join("cluster");
    let recipe = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recipes/transfer.json");
    // At info, the learner logs the adapter it brought up.
    let stdout = ok_with(
        &[
            "cluster",
            "local",
            "--data",
            &data,
            "--run",
            run.to_str().expect("a utf-8 path"),
            "--recipe",
            recipe.to_str().expect("a utf-8 path"),
            "--preset",
            "tiny-pooled",
            "--variant",
            "no-vg",
            "--expert-states",
            "--segments",
            "8",
            "--segment-len",
            "1",
            "--workers",
            "1",
            "--steps",
            "4",
            "--eval-tasks",
            "5",
            "--device",
            "wgpu",
        ],
        &[("NEONAV_LOG", "info")],
    );
    assert!(
        stdout.contains("trained 4 updates"),
        "cluster local's closing lines: {stdout}"
    );
    let learner_log =
        std::fs::read_to_string(run.join("logs/learner.log")).expect("the learner's log");
    assert!(
        learner_log.contains("wgpu device up"),
        "the learner trained on wgpu: {learner_log}"
    );
}

#[test]
fn no_adapter_is_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let data = tiny_benchmark(dir.path());
    let out = dir.path().join("run");
    // The Vulkan loader finds no driver, and EGL no vendor library for OpenGL (through
    // which wgpu otherwise finds llvmpipe when lavapipe is hidden).
    let hidden = [
        ("VK_ICD_FILENAMES", "/nonexistent/icd.json"),
        ("VK_DRIVER_FILES", "/nonexistent/icd.json"),
        ("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent/egl.json"),
    ];
    let result = neonav(
        &[
            "train",
            "--data",
            &data,
            "--out",
            out.to_str().expect("a utf-8 path"),
            "--preset",
            "tiny",
            "--steps",
            "1",
            "--device",
            "wgpu",
        ],
        &hidden,
    );
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "train without an adapter fails");
    assert_eq!(
        result.status.code(),
        Some(1),
        "an error exit, not a panic: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    assert!(
        stderr.contains("no wgpu adapter") && stderr.contains("mesa-vulkan-drivers"),
        "the error says what is missing and what to install: {stderr}"
    );
    assert!(!out.join("checkpoints").exists(), "nothing was written");
}
