//! The encoder's im2col convolution against a float64 direct convolution and against burn's
//! own `conv2d`: the forward pass, and both gradients (by the adjoint identities and through
//! autodiff).

use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use neonav_model::conv::conv2d_square;
use neonav_model::im2col::{self, ConvShape};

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
            &im2col::forward(&s, &x, &w),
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
        let y = im2col::forward(&s, &x, &w);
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

fn burn_reference(x: Tensor<4>, w: Tensor<4>, stride: usize, padding: usize) -> Tensor<4> {
    conv2d(
        x,
        w,
        None,
        ConvOptions::new([stride; 2], [padding; 2], [1, 1], 1),
    )
}

fn as_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

#[test]
fn the_operation_and_its_gradients_match_burns_conv2d_under_autodiff() {
    let dev = Device::flex().autodiff();
    for s in shapes() {
        let tensor = |data: Vec<f32>, dims: [usize; 4]| {
            Tensor::<4>::from_data(TensorData::new(data, dims), &dev).require_grad()
        };
        let x_dims = [s.batch, s.in_channels, s.height, s.width];
        let w_dims = [s.out_channels, s.in_channels, s.kernel, s.kernel];
        let (x, w) = (values(s.input_len(), 6), values(s.weight_len(), 7));
        let out_dims = [s.batch, s.out_channels, s.out_height(), s.out_width()];
        let weights = Tensor::<4>::random(out_dims, Distribution::Default, &dev);

        let ours = (tensor(x.clone(), x_dims), tensor(w.clone(), w_dims));
        let y = conv2d_square(ours.0.clone(), ours.1.clone(), s.stride, s.padding);
        let grads = (y.clone() * weights.clone()).sum().backward();
        let ours_grads = (ours.0.grad(&grads), ours.1.grad(&grads));

        let theirs = (tensor(x.clone(), x_dims), tensor(w.clone(), w_dims));
        let y_ref = burn_reference(theirs.0.clone(), theirs.1.clone(), s.stride, s.padding);
        let grads = (y_ref.clone() * weights.clone()).sum().backward();
        let theirs_grads = (theirs.0.grad(&grads), theirs.1.grad(&grads));

        let widen = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<_>>();
        let y = as_vec(y);
        assert_close(&y, &widen(as_vec(y_ref)), &format!("{s:?} output"));
        let (Some(dx), Some(dw)) = ours_grads else {
            panic!("{s:?}: no gradient reached the inputs");
        };
        // The same bits as the kernels themselves: the flex path was taken, not burn's.
        let (dx, dw) = (as_vec(dx), as_vec(dw));
        let g = as_vec(weights);
        assert_eq!(
            y,
            im2col::forward(&s, &x, &w),
            "{s:?}: output not from the kernels"
        );
        assert_eq!(dx, im2col::input_grad(&s, &w, &g), "{s:?}: input grad");
        assert_eq!(dw, im2col::weight_grad(&s, &x, &g), "{s:?}: kernel grad");
        let (Some(dx_ref), Some(dw_ref)) = theirs_grads else {
            panic!("{s:?}: burn gave no gradient");
        };
        assert_close(&dx, &widen(as_vec(dx_ref)), &format!("{s:?} input grad"));
        assert_close(&dw, &widen(as_vec(dw_ref)), &format!("{s:?} kernel grad"));
    }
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
    let ours = as_vec(conv2d_square(x.clone(), w.clone(), s.stride, s.padding));
    let theirs = as_vec(burn_reference(x, w, s.stride, s.padding));
    let theirs: Vec<f64> = theirs.into_iter().map(f64::from).collect();
    assert_close(&ours, &theirs, "plain flex");
}
