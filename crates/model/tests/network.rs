//! The network on the tiny preset: shapes, loss terms by hand, a learning step, spectral
//! norm against a float64 reference.

use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use neonav_model::config::{LatentStd, NetworkConfig, Variant};
use neonav_model::layers::spectral_norm::SnConv2dConfig;
use neonav_model::training::loss::{bce_with_logits, cross_entropy, kl_prior_posterior, mse};

fn device() -> Device {
    Device::flex().autodiff()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

#[test]
fn every_variant_has_the_right_output_shapes() {
    let dev = device();
    for variant in Variant::ALL.into_iter().filter(|v| *v != Variant::Random) {
        let cfg = NetworkConfig::preset("tiny").unwrap().with_variant(variant);
        let model = cfg.init(&dev).unwrap();
        let f = cfg.feature;
        let b = 3;
        let images = Tensor::<4>::random([b, 2, 16, 16], Distribution::Default, &dev);
        let feats = model.phi.forward(images);
        assert_eq!(feats.dims(), [b, f]);
        let views = Tensor::<3>::random([b, 4, f], Distribution::Default, &dev);
        let target = Tensor::<2>::random([b, f], Distribution::Default, &dev);
        assert_eq!(model.fuse(views.clone(), target.clone()).dims(), [b, 4 * f]);
        let prev = Tensor::<2>::zeros([b, 7], &dev);
        let eps = Tensor::<2>::zeros([b, f], &dev);
        let out = model.heads(views, target, prev.clone(), eps.clone(), Some((prev, eps)));
        assert_eq!(out.logits.dims(), [b, 7], "{variant}");
        assert_eq!(
            out.collision.as_ref().map(|t| t.dims()),
            variant.collision_head().then_some([b, 7]),
            "{variant}"
        );
        assert_eq!(
            out.target_check.as_ref().map(|t| t.dims()),
            variant.target_checker().then_some([b, 2]),
            "{variant}"
        );
        assert_eq!(
            out.neo.as_ref().map(|t| t.dims()),
            variant.generative().then_some([b, f]),
            "{variant}"
        );
        assert_eq!(
            out.neo_prior.as_ref().map(|t| t.dims()),
            variant.generative().then_some([b, f]),
            "{variant}"
        );
    }
}

#[test]
fn the_latent_code_is_sampled_with_the_standard_deviation_the_config_names() {
    let dev = Device::flex();
    for (latent_std, expected) in [
        (None, LatentStd::ExpHalf),
        (Some(LatentStd::ExpHalf), LatentStd::ExpHalf),
        (Some(LatentStd::Softplus), LatentStd::Softplus),
    ] {
        let cfg = NetworkConfig::preset("tiny")
            .unwrap()
            .with_latent_std(latent_std);
        let model = cfg.init(&dev).unwrap();
        assert_eq!(model.latent_std, expected);
        let f = cfg.feature;
        let b = 2;
        let views = Tensor::<3>::random([b, 4, f], Distribution::Default, &dev);
        let target = Tensor::<2>::random([b, f], Distribution::Default, &dev);
        let prev = Tensor::<2>::zeros([b, 7], &dev);
        let eps = Tensor::<2>::random([b, f], Distribution::Normal(0.0, 1.0), &dev);
        let out = model.heads(views, target, prev, eps.clone(), None);
        let (mu, s) = (values(out.mu_q.unwrap()), values(out.s_q.unwrap()));
        let z: Vec<f32> = mu
            .iter()
            .zip(&s)
            .zip(values(eps))
            .map(|((m, s), e)| {
                let std = match expected {
                    LatentStd::ExpHalf => (s / 2.0).exp(),
                    LatentStd::Softplus => *s,
                };
                m + std * e
            })
            .collect();
        let z = Tensor::<2>::from_data(TensorData::new(z, [b, f]), &dev);
        let by_hand = values(model.decoder.as_ref().unwrap().forward(z));
        let neo = values(out.neo.unwrap());
        for (a, h) in neo.iter().zip(&by_hand) {
            assert!(
                (a - h).abs() <= 1e-5 * (1.0 + h.abs()),
                "{latent_std:?}: {a} vs {h}"
            );
        }
    }
}

#[test]
fn acting_from_cached_fusion_halves_matches_the_full_heads() {
    let dev = Device::flex();
    for variant in Variant::ALL.into_iter().filter(|v| *v != Variant::Random) {
        let cfg = NetworkConfig::preset("tiny").unwrap().with_variant(variant);
        let model = cfg.init(&dev).unwrap();
        let f = cfg.feature;
        let b = 2;
        let views = Tensor::<3>::random([b, 4, f], Distribution::Default, &dev);
        let target = Tensor::<2>::random([b, f], Distribution::Default, &dev);
        let prev = Tensor::<2>::zeros([b, 7], &dev);
        let eps = Tensor::<2>::random([b, f], Distribution::Normal(0.0, 1.0), &dev);
        let full = model.heads(
            views.clone(),
            target.clone(),
            prev.clone(),
            eps.clone(),
            None,
        );
        let view_parts = model
            .fuse_view_part(views.clone().reshape([b * 4, f]))
            .reshape([b, 4, f]);
        let target_part = model.fuse_target_part(target).reshape([b, 1, f]);
        let current = views.narrow(1, 0, 1).reshape([b, f]);
        let (logits, target_check) =
            model.act_from_parts(current, view_parts + target_part, prev, eps);
        let close = |a: Vec<f32>, b: Vec<f32>| {
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b) {
                assert!(
                    (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                    "{variant}: {x} vs {y}"
                );
            }
        };
        close(values(full.logits), values(logits));
        assert_eq!(
            full.target_check.is_some(),
            target_check.is_some(),
            "{variant}"
        );
        if let (Some(a), Some(b)) = (full.target_check, target_check) {
            close(values(a), values(b));
        }
    }
}

#[test]
fn the_fusions_first_layer_applies_the_target_once_as_the_whole_layer_would_per_view() {
    use neonav_model::config::Fusion;
    let dev = device();
    for fusion in [Fusion::Concat, Fusion::Compare] {
        let mut cfg = NetworkConfig::preset("tiny").unwrap();
        cfg.fusion = Some(fusion);
        let model = cfg.init(&dev).unwrap();
        let f = cfg.feature;
        let b = 3;
        let views = Tensor::<3>::random([b, 4, f], Distribution::Default, &dev).require_grad();
        let target = Tensor::<2>::random([b, f], Distribution::Default, &dev).require_grad();
        let fast = model.fuse_first_layer(views.clone(), target.clone());
        // fc1 over every view's whole input, the target's part included.
        let expanded = target.clone().reshape([b, 1, f]).expand([b, 4, f]);
        let mut parts = vec![views.clone(), expanded.clone()];
        if fusion == Fusion::Compare {
            parts.push((views.clone() - expanded.clone()).abs());
            parts.push(views.clone() * expanded);
        }
        let whole = model
            .fuse1
            .forward(Tensor::cat(parts, 2).reshape([b * 4, fusion.width() * f]))
            .reshape([b, 4, f]);
        let close = |a: Vec<f32>, c: Vec<f32>, what: &str| {
            assert_eq!(a.len(), c.len());
            for (x, y) in a.iter().zip(&c) {
                assert!(
                    (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                    "{fusion:?} {what}: {x} vs {y}"
                );
            }
        };
        close(values(fast.clone()), values(whole.clone()), "output");
        // And the same gradients, into the inputs and into fc1's weight.
        let weights = Tensor::<3>::random([b, 4, f], Distribution::Default, &dev);
        let grads_fast = (fast * weights.clone()).sum().backward();
        let grads_whole = (whole * weights).sum().backward();
        for (name, fast, whole) in [
            (
                "views",
                views.grad(&grads_fast).map(values),
                views.grad(&grads_whole).map(values),
            ),
            (
                "target",
                target.grad(&grads_fast).map(values),
                target.grad(&grads_whole).map(values),
            ),
            (
                "fc1 weight",
                model.fuse1.weight.val().grad(&grads_fast).map(values),
                model.fuse1.weight.val().grad(&grads_whole).map(values),
            ),
        ] {
            close(fast.expect(name), whole.expect(name), name);
        }
    }
}

#[test]
fn the_paper_preset_has_the_designed_shapes() {
    let dev = Device::flex();
    let cfg = NetworkConfig::preset("paper").unwrap();
    let model = cfg.init(&dev).unwrap();
    let channels: Vec<[usize; 4]> = model
        .phi
        .convs
        .iter()
        .map(|c| c.weight.val().dims())
        .collect();
    assert_eq!(
        channels,
        vec![
            [64, 2, 4, 4],
            [128, 64, 4, 4],
            [256, 128, 4, 4],
            [512, 256, 4, 4]
        ]
    );
    assert_eq!(
        model.phi.last.as_ref().unwrap().weight.val().dims(),
        [512, 512, 4, 4]
    );
    assert_eq!(model.fuse1.weight.val().dims(), [1024, 512]);
    let ctrl: Vec<[usize; 2]> = model
        .controller
        .layers
        .iter()
        .map(|l| l.weight.val().dims())
        .collect();
    assert_eq!(ctrl, vec![[1536, 1024], [1024, 512], [512, 256], [256, 7]]);
    let tcm: Vec<[usize; 2]> = model
        .target_check
        .as_ref()
        .unwrap()
        .layers
        .iter()
        .map(|l| l.weight.val().dims())
        .collect();
    assert_eq!(tcm, vec![[2048, 1024], [1024, 512], [512, 2]]);
    let out = model.phi.forward(Tensor::zeros([1, 2, 64, 64], &dev));
    assert_eq!(out.dims(), [1, 512]);
}

#[test]
fn loss_terms_match_hand_computations() {
    let dev = Device::flex();
    // CE of logits [0, ln 3] against class 1: −log(3/4).
    let logits = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 3f32.ln()], [1, 2]), &dev);
    let labels = Tensor::<1, Int>::from_data(TensorData::new(vec![1i64], [1]), &dev);
    let ce = values(cross_entropy(logits, labels))[0];
    assert!((ce - (-(0.75f32).ln())).abs() < 1e-6, "{ce}");
    // BCE with logits of x = 0 is ln 2 whatever the target; of x = 2, y = 1: ln(1 + e^−2).
    let x = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 2.0], [1, 2]), &dev);
    let y = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 1.0], [1, 2]), &dev);
    let bce = values(bce_with_logits(x, y))[0];
    let expected = (2f32.ln() + (1.0 + (-2f32).exp()).ln()) / 2.0;
    assert!((bce - expected).abs() < 1e-6, "{bce} vs {expected}");
    // MSE.
    let a = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 2.0], [1, 2]), &dev);
    let b = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 4.0], [1, 2]), &dev);
    assert!((values(mse(a, b))[0] - 2.5).abs() < 1e-6);
    // KL of identical Gaussians is 0; with σp = 1, σq = 2, μ equal: (1 − 4)/8 + ln 2.
    let one = Tensor::<2>::ones([1, 1], &dev);
    let zero = Tensor::<2>::zeros([1, 1], &dev);
    assert!(
        values(kl_prior_posterior(
            zero.clone(),
            one.clone(),
            zero.clone(),
            one.clone()
        ))[0]
            .abs()
            < 1e-6
    );
    let kl = values(kl_prior_posterior(
        zero.clone(),
        one.clone(),
        zero,
        one * 2.0,
    ))[0];
    assert!((kl - (-3.0 / 8.0 + 2f32.ln())).abs() < 1e-5, "{kl}");
}

#[test]
fn the_encoder_shortcuts_give_the_plain_convolutions_results() {
    use burn::tensor::activation::{leaky_relu, relu};
    use burn::tensor::module::conv2d;
    use burn::tensor::ops::ConvOptions;
    let dev = Device::flex();
    let cfg = NetworkConfig::preset("tiny").unwrap();
    let model = cfg.init(&dev).unwrap();
    let phi = &model.phi;
    // Batches on both sides of the spectral norm's choice (scale the output or the kernel).
    for n in [1, 64] {
        let images = Tensor::<4>::random([n, 2, 16, 16], Distribution::Default, &dev);
        let mut x = images.clone();
        for conv in &phi.convs {
            let sigma = conv.sigma().reshape([1, 1, 1, 1]);
            let plain = conv2d(
                x.clone(),
                conv.weight.val() / sigma,
                Some(conv.bias.val()),
                ConvOptions::new([2, 2], [1, 1], [1, 1], 1),
            );
            let activated = leaky_relu(plain, 0.1);
            let ours = conv.forward(
                x.clone(),
                neonav_model::layers::conv::Activation::LeakyRelu(0.1),
            );
            for (a, b) in values(ours).iter().zip(values(activated.clone())) {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "batch {n}: {a} vs {b}"
                );
            }
            x = activated;
        }
        let last = phi.last.as_ref().unwrap().forward(x);
        let [_, f, _, _] = last.dims();
        let expected = relu(phi.fc.forward(last.reshape([n, f])));
        for (a, b) in values(phi.forward(images)).iter().zip(values(expected)) {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                "batch {n}: {a} vs {b}"
            );
        }
    }
}

#[test]
fn spectral_norm_matches_a_float64_power_iteration() {
    let dev = Device::flex();
    // Fixed weights: the check of the estimate at initialisation depends on the gap between
    // W's top two singular values, which an unseeded draw occasionally makes too small.
    dev.seed(0);
    let mut conv = SnConv2dConfig::new([3, 5], 3).init(&dev);
    let at_init = values(conv.sigma())[0] as f64;
    // A random W may have its top two singular values close together, and power
    // iteration converges at (σ₂/σ₁)² per step: iterate until that cannot matter.
    for _ in 0..2000 {
        conv.power_iteration();
    }
    let sigma = values(conv.sigma())[0] as f64;
    // Reference: the largest singular value of W [5, 27] by f64 power iteration on WᵀW.
    let w: Vec<f64> = values(conv.weight.val())
        .into_iter()
        .map(|x| x as f64)
        .collect();
    let (rows, cols) = (5, 27);
    let mut v = vec![1.0f64; cols];
    let mut s = 0.0;
    for _ in 0..5000 {
        let wv: Vec<f64> = (0..rows)
            .map(|r| (0..cols).map(|c| w[r * cols + c] * v[c]).sum())
            .collect();
        let wtwv: Vec<f64> = (0..cols)
            .map(|c| (0..rows).map(|r| w[r * cols + c] * wv[r]).sum())
            .collect();
        let norm = wtwv.iter().map(|x| x * x).sum::<f64>().sqrt();
        v = wtwv.iter().map(|x| x / norm).collect();
        s = norm.sqrt();
    }
    assert!((sigma - s).abs() / s < 1e-3, "burn {sigma} vs f64 {s}");
    // Initialisation already iterates: a fresh layer's estimate is close.
    assert!(
        (at_init - s).abs() / s < 0.05,
        "at init {at_init} vs f64 {s}"
    );
    // The normalised kernel has spectral norm 1: its output scales accordingly.
    let x = Tensor::<4>::random([1, 3, 8, 8], Distribution::Default, &dev);
    let y = conv.forward(x, neonav_model::layers::conv::Activation::Identity);
    assert_eq!(y.dims(), [1, 5, 6, 6]);
}

#[test]
fn a_gradient_step_lowers_the_loss_on_a_fixed_batch() {
    use neonav_model::config::LossConfig;
    use neonav_model::training::batch::random_batch;
    use neonav_model::training::trainer::{OptimConfig, Trainer};
    let dev = device();
    // A fixed seed makes the initial weights and the batch the same in every run.
    dev.seed(7);
    let cfg = NetworkConfig::preset("tiny").unwrap();
    let optim = OptimConfig {
        learning_rate: 1e-3,
        ..OptimConfig::default()
    };
    let mut trainer = Trainer::new(cfg, LossConfig::reference(), optim, &dev).unwrap();
    let batch = random_batch(&trainer.network, 12, &dev);
    let first = trainer.update(&batch).unwrap().loss.total;
    let mut last = first;
    for _ in 0..30 {
        last = trainer.update(&batch).unwrap().loss.total;
    }
    assert!(last < first * 0.8, "loss went from {first} to {last}");
    assert_eq!(trainer.step, 31);
}

/// Every trainable weight of `model`, in name order (the spectral norm's u and v, which the
/// power iteration moves on its own, left out).
fn flat_weights(model: &neonav_model::NeoNav) -> Vec<f32> {
    let bytes = neonav_model::checkpoint::weights_bytes(model, std::path::Path::new("x")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors = st.tensors();
    tensors.retain(|(name, _)| !(name.ends_with(".u") || name.ends_with(".v")));
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    tensors
        .iter()
        .flat_map(|(_, t)| {
            t.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn a_tight_gradient_clip_shrinks_an_update_and_no_clip_leaves_it_whole() {
    use neonav_model::config::LossConfig;
    use neonav_model::training::batch::random_batch;
    use neonav_model::training::trainer::{OptimConfig, Trainer};
    let dev = device();
    let cfg = NetworkConfig::preset("tiny").unwrap();
    let fresh = |max_grad_norm| {
        let optim = OptimConfig {
            max_grad_norm,
            ..OptimConfig::default()
        };
        Trainer::new(cfg.clone(), LossConfig::reference(), optim, &dev).unwrap()
    };
    // One update from the same weights on the same batch (the device's generator is shared
    // with the tests running beside this one, so the weights are copied, not re-drawn):
    // its pre-clip norm and how far it moves the weights.
    let start = fresh(None);
    let batch = random_batch(&start.network, 12, &dev);
    let update = |max_grad_norm| {
        let mut trainer = fresh(max_grad_norm);
        trainer.model = start.model.clone();
        let before = flat_weights(&trainer.model);
        let norm = trainer.update(&batch).unwrap().grad_norm;
        let after = flat_weights(&trainer.model);
        assert_eq!(before.len(), after.len());
        let moved = before
            .iter()
            .zip(&after)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        (norm, moved)
    };
    let (free_norm, free) = update(None);
    let (clipped_norm, clipped) = update(Some(1e-4));
    // Far above the clip either way (the latent noise differs between the two updates).
    assert!(
        free_norm > 1e-2 && clipped_norm > 1e-2,
        "{free_norm} and {clipped_norm}"
    );
    // RMSprop normalises each gradient by its running scale, but a gradient clipped far
    // below RMSprop's ε takes a much smaller step.
    assert!(
        free > 0.0 && clipped < 0.1 * free,
        "moved {free} unclipped, {clipped} clipped"
    );

    for (bad, field) in [
        (
            OptimConfig {
                max_grad_norm: Some(0.0),
                ..OptimConfig::default()
            },
            "max_grad_norm",
        ),
        (
            OptimConfig {
                learning_rate: f64::NAN,
                ..OptimConfig::default()
            },
            "learning_rate",
        ),
        (
            OptimConfig {
                alpha: 1.0,
                ..OptimConfig::default()
            },
            "alpha",
        ),
        (
            OptimConfig {
                decay_steps: Some(0),
                ..OptimConfig::default()
            },
            "decay_steps",
        ),
    ] {
        let err = Trainer::new(cfg.clone(), LossConfig::reference(), bad, &dev)
            .err()
            .expect("refused")
            .to_string();
        assert!(err.contains(field), "{err}");
    }
}

/// The per-pixel mean of `n` images of `per` values each, in float64.
fn pixel_mean(images: &[f32], n: usize, per: usize) -> Vec<f32> {
    (0..per)
        .map(|i| ((0..n).map(|k| images[k * per + i] as f64).sum::<f64>() / n as f64) as f32)
        .collect()
}

#[test]
fn a_centring_encoder_subtracts_the_mean_image_it_was_given() {
    let dev = Device::flex();
    let (n, per) = (5, 2 * 16 * 16);
    let model = NetworkConfig::preset("tiny")
        .unwrap()
        .with_center_input(Some(true))
        .init(&dev)
        .unwrap();
    let images = Tensor::<4>::random([n, 2, 16, 16], Distribution::Default, &dev);
    let pixels = values(images.clone());
    let mut centred = model.clone();
    assert!(centred.phi.set_input_mean(&images));
    let mean = pixel_mean(&pixels, n, per);
    let shifted: Vec<f32> = pixels
        .iter()
        .enumerate()
        .map(|(k, v)| v - mean[k % per])
        .collect();
    // Until a mean is set it is zero, so the unset encoder on shifted images is the
    // reference.
    let expected = values(model.phi.forward(Tensor::from_data(
        TensorData::new(shifted, [n, 2, 16, 16]),
        &dev,
    )));
    let uncentred = values(model.phi.forward(images.clone()));
    let got = values(centred.phi.forward(images));
    for (a, b) in got.iter().zip(&expected) {
        assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} vs {b}");
    }
    assert_ne!(got, uncentred, "centring changed nothing");
    // An encoder that does not centre holds no mean and ignores the call.
    let mut plain = NetworkConfig::preset("tiny").unwrap().init(&dev).unwrap();
    assert!(
        !plain
            .phi
            .set_input_mean(&Tensor::zeros([1, 2, 16, 16], &dev))
    );
    assert!(plain.phi.input_mean.is_none());
}

#[test]
fn a_fresh_trainer_takes_its_mean_image_from_the_first_batch_and_never_trains_it() {
    use neonav_model::config::LossConfig;
    use neonav_model::training::batch::random_batch;
    use neonav_model::training::trainer::{OptimConfig, Trainer};
    let dev = device();
    let cfg = NetworkConfig::preset("tiny")
        .unwrap()
        .with_center_input(Some(true));
    let mut trainer =
        Trainer::new(cfg, LossConfig::reference(), OptimConfig::default(), &dev).unwrap();
    let first = random_batch(&trainer.network, 4, &dev);
    let mean_of = |t: &Trainer| values(t.model.phi.input_mean.as_ref().unwrap().val());
    assert!(mean_of(&trainer).iter().all(|&v| v == 0.0));
    trainer.update(&first).unwrap();
    let [n, _, _, _] = first.images.dims();
    let expected = pixel_mean(&values(first.images.clone()), n, 2 * 16 * 16);
    let set = mean_of(&trainer);
    for (a, b) in set.iter().zip(&expected) {
        assert!((a - b).abs() <= 1e-5, "{a} vs {b}");
    }
    // Later batches and the optimiser leave it alone.
    for _ in 0..3 {
        let batch = random_batch(&trainer.network, 4, &dev);
        trainer.update(&batch).unwrap();
    }
    assert_eq!(mean_of(&trainer), set);
}

#[test]
fn a_decaying_learning_rate_falls_linearly_and_stops_the_weights_at_its_end() {
    use burn::module::Module;
    use neonav_model::config::LossConfig;
    use neonav_model::training::batch::random_batch;
    use neonav_model::training::trainer::{OptimConfig, Trainer};
    let optim = OptimConfig {
        learning_rate: 1e-3,
        decay_steps: Some(4),
        ..OptimConfig::default()
    };
    let rates: Vec<f64> = (0..6).map(|s| optim.learning_rate_at(s)).collect();
    let want = [1e-3, 7.5e-4, 5e-4, 2.5e-4, 0.0, 0.0];
    for (got, want) in rates.iter().zip(want) {
        assert!((got - want).abs() < 1e-12, "{rates:?}");
    }
    assert_eq!(OptimConfig::default().learning_rate_at(1_000_000), 1e-4);

    let dev = device();
    let cfg = NetworkConfig::preset("tiny").unwrap();
    let mut trainer = Trainer::new(cfg, LossConfig::reference(), optim, &dev).unwrap();
    let batch = random_batch(&trainer.network, 4, &dev);
    let weights = |t: &Trainer| values(t.model.valid().fuse1.weight.val());
    let start = weights(&trainer);
    for _ in 0..4 {
        trainer.update(&batch).unwrap();
    }
    let at_end = weights(&trainer);
    assert_ne!(at_end, start, "the first four updates train");
    trainer.update(&batch).unwrap();
    assert_eq!(
        weights(&trainer),
        at_end,
        "an update past the decay moves nothing"
    );
}

/// Each parameter's gradient, or `None` where it has none, in the module's visiting order.
struct GradientPresence<'a> {
    grads: &'a burn::optim::GradientsParams,
    found: Vec<Option<Vec<f32>>>,
}

impl burn::module::ModuleVisitor for GradientPresence<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        self.found.push(
            self.grads
                .get::<D>(param.id)
                .map(|g| g.into_data().try_into_vec::<f32>().unwrap()),
        );
    }
}

/// Each parameter's gradient (`None`: not trained) of the reference loss on `batch` with
/// the latent `noise`: one draw of both for every network compared, since tests running
/// beside this one draw from the same device's generator.
fn gradients_of(
    model: &neonav_model::NeoNav,
    batch: &neonav_model::training::batch::Batch,
    noise: &neonav_model::training::trainer::LatentNoise,
) -> Vec<Option<Vec<f32>>> {
    use burn::module::Module;
    use neonav_model::training::loss::loss;
    use neonav_model::training::trainer::forward_batch_with;
    let (out, next) = forward_batch_with(model, batch, noise.clone());
    let next = next.map(|n| n.detach());
    let config = neonav_model::LossConfig::reference();
    let (total, _) = loss(&config, &out, next, &batch.labels, None).unwrap();
    let grads = burn::optim::GradientsParams::from_grads(total.backward(), model);
    let mut visitor = GradientPresence {
        grads: &grads,
        found: Vec::new(),
    };
    model.visit(&mut visitor);
    visitor.found
}

/// A fresh network trains the same parameters as the same network loaded from its own
/// weights (a resumed or fine-tuned run), with the same gradients: its zero-initialised
/// biases among them. They once stayed at zero in every run trained from scratch.
#[test]
fn a_fresh_network_trains_every_parameter_a_loaded_one_does() {
    use neonav_model::checkpoint::{model_from_weights, weights_bytes};
    let dev = device();
    for preset in ["tiny", "tiny-pooled"] {
        let cfg = NetworkConfig::preset(preset).unwrap();
        let mut fresh = cfg.init(&dev).unwrap();
        fresh.power_iteration();
        let origin = std::path::Path::new("in memory");
        let bytes = weights_bytes(&fresh, origin).unwrap();
        let loaded = model_from_weights(&cfg, bytes, &dev, origin).unwrap();
        let batch = neonav_model::training::batch::random_batch(&cfg, 4, &dev);
        let noise = neonav_model::training::trainer::LatentNoise::draw(4, cfg.feature, &dev);
        let of_fresh = gradients_of(&fresh, &batch, &noise);
        let of_loaded = gradients_of(&loaded, &batch, &noise);
        assert_eq!(of_fresh.len(), of_loaded.len());
        let trained = of_fresh.iter().filter(|g| g.is_some()).count();
        for (i, (a, b)) in of_fresh.iter().zip(&of_loaded).enumerate() {
            assert_eq!(
                a.is_some(),
                b.is_some(),
                "{preset}: parameter {i} is trained in one network and not the other"
            );
            if let (Some(a), Some(b)) = (a, b) {
                let diff = a
                    .iter()
                    .zip(b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0f32, f32::max);
                assert!(
                    diff < 1e-5,
                    "{preset}: parameter {i}'s gradients differ by {diff}"
                );
            }
        }
        // Weights and biases of every layer; only the spectral norm's u and v (and a pooled
        // encoder's fixed input) are left out.
        assert!(
            trained * 2 > of_fresh.len(),
            "{preset}: {trained} of {} trained",
            of_fresh.len()
        );
    }
}
