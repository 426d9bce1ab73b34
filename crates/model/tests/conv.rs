//! The encoder's im2col convolution against a float64 direct convolution and against burn's
//! own `conv2d`: the forward pass, both gradients (by the adjoint identities and through
//! autodiff), and the fused bias and leaky ReLU with their gradients.

use burn::tensor::activation::leaky_relu;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use neonav_model::layers::conv::{Activation, conv2d_square};
use neonav_model::layers::im2col::{self, ConvShape, Epilogue};

/// Shapes the encoder uses (stride 2, padding 1, 4×4) and others that exercise the edges:
/// odd sizes, no padding, stride 1 and 3, a batch spread over several chunks, one image.
fn shapes() -> Vec<ConvShape> {
    let shape = |batch, in_channels, side, out_channels, kernel, stride, padding| ConvShape {
        batch,
        in_channels,
        height: side,
        width: side + 1,
        out_channels,
        kernel,
        stride,
        padding,
    };
    vec![
        shape(3, 2, 16, 4, 4, 2, 1),
        shape(40, 3, 8, 5, 4, 2, 1),
        shape(1, 4, 9, 3, 3, 1, 0),
        shape(2, 3, 11, 2, 3, 3, 2),
        shape(5, 6, 4, 7, 4, 2, 1),
    ]
}

/// Deterministic values in [-1, 1).
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f64 / (1u64 << 23) as f64 - 1.0) as f32
        })
        .collect()
}

/// The textbook loop, in float64.
fn direct_forward(s: &ConvShape, x: &[f32], w: &[f32]) -> Vec<f64> {
    let (oh, ow, k) = (s.out_height(), s.out_width(), s.kernel);
    let mut out = vec![0.0; s.output_len()];
    for n in 0..s.batch {
        for o in 0..s.out_channels {
            for y in 0..oh {
                for xo in 0..ow {
                    let mut sum = 0.0f64;
                    for c in 0..s.in_channels {
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (y * s.stride + ky) as isize - s.padding as isize;
                                let ix = (xo * s.stride + kx) as isize - s.padding as isize;
                                if iy < 0
                                    || ix < 0
                                    || iy >= s.height as isize
                                    || ix >= s.width as isize
                                {
                                    continue;
                                }
                                let xi = ((n * s.in_channels + c) * s.height + iy as usize)
                                    * s.width
                                    + ix as usize;
                                let wi = ((o * s.in_channels + c) * k + ky) * k + kx;
                                sum += x[xi] as f64 * w[wi] as f64;
                            }
                        }
                    }
                    out[((n * s.out_channels + o) * oh + y) * ow + xo] = sum;
                }
            }
        }
    }
    out
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(a, b)| *a as f64 * *b as f64).sum()
}

fn assert_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (*g as f64 - w).abs() <= 1e-5 * scale,
            "{what}[{i}]: {g} against {w}"
        );
    }
}

#[test]
fn the_forward_pass_matches_a_direct_float64_convolution() {
    for s in shapes() {
        let s = s.checked().expect("valid shape");
        let x = values(s.input_len(), 1);
        let w = values(s.weight_len(), 2);
        assert_close(
            &im2col::forward(&s, &x, &w, Epilogue::default()),
            &direct_forward(&s, &x, &w),
            &format!("{s:?}"),
        );
    }
}

#[test]
fn both_gradients_are_the_adjoints_of_the_forward_pass() {
    // For a linear map y = A·v, ⟨A·v, g⟩ = ⟨v, Aᵀ·g⟩: the input gradient is the adjoint in x,
    // the kernel gradient the adjoint in w.
    for s in shapes() {
        let x = values(s.input_len(), 3);
        let w = values(s.weight_len(), 4);
        let g = values(s.output_len(), 5);
        let y = im2col::forward(&s, &x, &w, Epilogue::default());
        let forward_side = dot(&y, &g);
        let dx = im2col::input_grad(&s, &w, &g);
        let dw = im2col::weight_grad(&s, &x, &g);
        // Rounding grows with the sum of the terms' magnitudes, not with their signed sum.
        let magnitude: f64 = y
            .iter()
            .zip(&g)
            .map(|(y, g)| (*y as f64 * *g as f64).abs())
            .sum();
        let tolerance = 1e-5 * magnitude.max(1.0);
        assert!(
            (dot(&x, &dx) - forward_side).abs() <= tolerance,
            "{s:?}: input"
        );
        assert!(
            (dot(&w, &dw) - forward_side).abs() <= tolerance,
            "{s:?}: kernel"
        );
    }
}

#[test]
fn an_invalid_shape_is_refused() {
    let mut s = shapes()[0];
    s.kernel = s.height + 2 * s.padding + 1;
    assert_eq!(s.checked(), None);
    let mut s = shapes()[0];
    s.stride = 0;
    assert_eq!(s.checked(), None);
}

fn as_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

/// Both activations the encoder's layers use, and a slope the kernels refuse to fuse.
const ACTIVATIONS: [Activation; 3] = [
    Activation::Identity,
    Activation::LeakyRelu(0.1),
    Activation::LeakyRelu(0.0),
];

fn burn_reference_with(
    x: Tensor<4>,
    w: Tensor<4>,
    b: Tensor<1>,
    s: &ConvShape,
    activation: Activation,
) -> Tensor<4> {
    let y = conv2d(
        x,
        w,
        Some(b),
        ConvOptions::new([s.stride; 2], [s.padding; 2], [1, 1], 1),
    );
    match activation {
        Activation::Identity => y,
        Activation::LeakyRelu(slope) => leaky_relu(y, f64::from(slope)),
    }
}

#[test]
fn the_operation_and_its_gradients_match_burns_conv2d_under_autodiff() {
    let dev = Device::flex().autodiff();
    for s in shapes() {
        for activation in ACTIVATIONS {
            let what = format!("{s:?} {activation:?}");
            let tensor = |data: Vec<f32>, dims: [usize; 4]| {
                Tensor::<4>::from_data(TensorData::new(data, dims), &dev).require_grad()
            };
            let bias_tensor = |data: Vec<f32>| {
                Tensor::<1>::from_data(TensorData::new(data, [s.out_channels]), &dev).require_grad()
            };
            let x_dims = [s.batch, s.in_channels, s.height, s.width];
            let w_dims = [s.out_channels, s.in_channels, s.kernel, s.kernel];
            let (x, w) = (values(s.input_len(), 6), values(s.weight_len(), 7));
            // Of the products' size, so that the activation sees both signs.
            let b = values(s.out_channels, 8);
            let out_dims = [s.batch, s.out_channels, s.out_height(), s.out_width()];
            let weights = Tensor::<4>::random(out_dims, Distribution::Default, &dev);

            // Fresh leaves through `op`, and the gradients of a weighted sum of its output.
            let run = |op: &dyn Fn(Tensor<4>, Tensor<4>, Tensor<1>) -> Tensor<4>| {
                let (xt, wt, bt) = (
                    tensor(x.clone(), x_dims),
                    tensor(w.clone(), w_dims),
                    bias_tensor(b.clone()),
                );
                let y = op(xt.clone(), wt.clone(), bt.clone());
                let grads = (y.clone() * weights.clone()).sum().backward();
                (y, (xt.grad(&grads), wt.grad(&grads), bt.grad(&grads)))
            };
            let (y, ours_grads) =
                run(&|x, w, b| conv2d_square(x, w, Some(b), s.stride, s.padding, activation));
            let (y_ref, theirs_grads) =
                run(&|x, w, b| burn_reference_with(x, w, b, &s, activation));

            let widen = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
            let y = as_vec(y);
            let y_ref = as_vec(y_ref);
            assert!(
                y.iter().any(|v| *v <= 0.0) && y.iter().any(|v| *v > 0.0),
                "{what}: the activation never saw one of the signs"
            );
            assert_close(&y, &widen(y_ref.clone()), &format!("{what} output"));
            let (Some(dx), Some(dw), Some(db)) = ours_grads else {
                panic!("{what}: no gradient reached the inputs");
            };
            let (dx, dw, db) = (as_vec(dx), as_vec(dw), as_vec(db));
            let g = as_vec(weights);
            let fused = match activation {
                Activation::Identity => Some(None),
                Activation::LeakyRelu(slope) if slope > 0.0 => Some(Some(slope)),
                Activation::LeakyRelu(_) => None,
            };
            if let Some(slope) = fused {
                // The same bits as the kernels themselves: the flex path was taken, not burn's.
                let epilogue = Epilogue {
                    bias: Some(&b),
                    negative_slope: slope,
                };
                let kernels_y = im2col::forward(&s, &x, &w, epilogue);
                assert_eq!(y, kernels_y, "{what}: output not from the kernels");
                let (pre, db_kernels) =
                    im2col::epilogue_grad(&s, &g, slope.map(|slope| (kernels_y.as_slice(), slope)));
                let pre = pre.unwrap_or_else(|| g.clone());
                assert_eq!(dx, im2col::input_grad(&s, &w, &pre), "{what}: input grad");
                assert_eq!(dw, im2col::weight_grad(&s, &x, &pre), "{what}: kernel grad");
                assert_eq!(db, db_kernels, "{what}: bias grad");
            } else {
                // Not fusable: burn's own operations, to the bit.
                assert_eq!(y, y_ref, "{what}: not burn's result");
            }
            let (Some(dx_ref), Some(dw_ref), Some(db_ref)) = theirs_grads else {
                panic!("{what}: burn gave no gradient");
            };
            assert_close(&dx, &widen(as_vec(dx_ref)), &format!("{what} input grad"));
            assert_close(&dw, &widen(as_vec(dw_ref)), &format!("{what} kernel grad"));
            assert_close(&db, &widen(as_vec(db_ref)), &format!("{what} bias grad"));
        }
    }
}

#[test]
fn the_epilogue_matches_a_direct_float64_computation() {
    let s = shapes()[1];
    let (x, w, b) = (
        values(s.input_len(), 9),
        values(s.weight_len(), 10),
        values(s.out_channels, 11),
    );
    let slope = 0.25f32;
    let epilogue = Epilogue {
        bias: Some(&b),
        negative_slope: Some(slope),
    };
    let y = im2col::forward(&s, &x, &w, epilogue);
    let positions = s.out_height() * s.out_width();
    let pre: Vec<f64> = direct_forward(&s, &x, &w)
        .iter()
        .enumerate()
        .map(|(i, v)| v + f64::from(b[i / positions % s.out_channels]))
        .collect();
    let want: Vec<f64> = pre
        .iter()
        .map(|&v| if v < 0.0 { v * f64::from(slope) } else { v })
        .collect();
    assert_close(&y, &want, "leaky output");

    // Backward: the pre-activation gradient is g where the pre-activation was non-negative
    // and slope · g elsewhere; the bias gradient sums it over images and positions.
    let g = values(s.output_len(), 12);
    let (pre_grad, db) = im2col::epilogue_grad(&s, &g, Some((&y, slope)));
    let pre_grad = pre_grad.expect("an activation has its own gradient");
    let want_pre: Vec<f64> = g
        .iter()
        .zip(&pre)
        .map(|(&g, &v)| {
            if v < 0.0 {
                f64::from(g * slope)
            } else {
                f64::from(g)
            }
        })
        .collect();
    assert_close(&pre_grad, &want_pre, "pre-activation grad");
    let mut want_db = vec![0.0f64; s.out_channels];
    for (i, v) in want_pre.iter().enumerate() {
        want_db[i / positions % s.out_channels] += v;
    }
    assert_close(&db, &want_db, "bias grad");
    let (none, db_identity) = im2col::epilogue_grad(&s, &g, None);
    assert!(
        none.is_none(),
        "without an activation the output gradient is used as it is"
    );
    let mut want_db = vec![0.0f64; s.out_channels];
    for (i, v) in g.iter().enumerate() {
        want_db[i / positions % s.out_channels] += f64::from(*v);
    }
    assert_close(&db_identity, &want_db, "bias grad, identity");
}

#[test]
fn without_autodiff_the_operation_matches_burns_conv2d() {
    let dev = Device::flex();
    let s = shapes()[1];
    let x = Tensor::<4>::random(
        [s.batch, s.in_channels, s.height, s.width],
        Distribution::Default,
        &dev,
    );
    let w = Tensor::<4>::random(
        [s.out_channels, s.in_channels, s.kernel, s.kernel],
        Distribution::Default,
        &dev,
    );
    let b = Tensor::<1>::random([s.out_channels], Distribution::Default, &dev);
    let activation = Activation::LeakyRelu(0.1);
    let ours = as_vec(conv2d_square(
        x.clone(),
        w.clone(),
        Some(b.clone()),
        s.stride,
        s.padding,
        activation,
    ));
    let theirs = as_vec(burn_reference_with(x, w, b, &s, activation));
    let theirs: Vec<f64> = theirs.into_iter().map(f64::from).collect();
    assert_close(&ours, &theirs, "plain flex");
}
