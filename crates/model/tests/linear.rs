//! The few-row products acting takes (σ of the spectral norm, the encoder's last
//! convolution), against burn's matmul.

use burn::tensor::{Bool, Device, Distribution, Tensor, TensorData};
use neonav_model::layers::linear;

fn as_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

/// Sums of `inputs` unit-variance products, added in another order: compared to their
/// spread, √inputs.
fn assert_close(got: &[f32], want: &[f32], inputs: usize, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = (inputs as f32).sqrt();
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 1e-5 * scale, "{what}[{i}]: {a} vs {b}");
    }
}

#[test]
fn few_rows_times_a_matrix_match_burns_matmul() {
    let dev = Device::flex();
    for (rows, inputs, outputs) in [
        // Weights large enough for the direct form (with more than one thread).
        (1, 512, 4096),
        (5, 1024, 1040),
        (8, 1100, 1024),
        // Small weights, and more rows than the direct form takes: burn's own product.
        (1, 64, 48),
        (9, 1024, 1024),
    ] {
        // A quarter of the inputs' columns zero, and negatives clamped, as after a ReLU: the
        // direct form skips the rows of w that only zeros multiply.
        let zero_columns = Tensor::<2, Bool>::from_data(
            TensorData::new(
                (0..rows * inputs)
                    .map(|i| i % inputs < inputs / 4)
                    .collect::<Vec<_>>(),
                [rows, inputs],
            ),
            &dev,
        );
        let x = Tensor::<2>::random([rows, inputs], Distribution::Normal(0.0, 1.0), &dev)
            .clamp_min(0.0)
            .mask_fill(zero_columns, 0.0);
        let w = Tensor::<2>::random([inputs, outputs], Distribution::Normal(0.0, 1.0), &dev);
        let what = format!("[{rows}, {inputs}] · [{inputs}, {outputs}]");
        let ours = as_vec(linear::matmul(x.clone(), w.clone()));
        let theirs = as_vec(x.clone().matmul(w.clone()));
        if linear::takes_direct_form(rows, inputs, outputs) {
            // The same bits as the direct product itself: that path was taken.
            let direct = linear::few_rows_product(
                &as_vec(x.clone()),
                &as_vec(w.clone()),
                [rows, inputs, outputs],
            );
            assert_eq!(ours, direct, "{what}: not the direct product");
            assert_close(&ours, &theirs, inputs, &what);
        } else {
            assert_eq!(ours, theirs, "{what}: not burn's own product");
        }
    }
}

#[test]
fn the_transposed_product_matches_burns_matmul() {
    let dev = Device::flex();
    // Lengths on both sides of the dot product's sixteen-wide blocks.
    for (rows, inputs, outputs) in [(1, 8192, 512), (5, 8195, 130), (8, 16, 3)] {
        let x = Tensor::<2>::random([rows, inputs], Distribution::Normal(0.0, 1.0), &dev);
        let w = Tensor::<2>::random([outputs, inputs], Distribution::Normal(0.0, 1.0), &dev);
        let what = format!("[{rows}, {inputs}] · [{outputs}, {inputs}]ᵀ");
        let ours = as_vec(linear::matmul_transposed(x.clone(), w.clone()));
        let theirs = as_vec(x.clone().matmul(w.clone().transpose()));
        // The direct product on every size, called as it is.
        let direct = linear::few_rows_product_transposed(
            &as_vec(x.clone()),
            &as_vec(w.clone()),
            [rows, inputs, outputs],
        );
        assert_close(&direct, &theirs, inputs, &format!("{what}, direct"));
        if linear::takes_direct_form(rows, inputs, outputs) {
            assert_eq!(ours, direct, "{what}: not the direct product");
        } else {
            assert_eq!(ours, theirs, "{what}: not burn's own product");
        }
    }
}

#[test]
fn under_autodiff_the_products_are_burns_and_differentiable() {
    let dev = Device::flex().autodiff();
    let x = Tensor::<2>::random([1, 1024], Distribution::Default, &dev).require_grad();
    let w = Tensor::<2>::random([1024, 1024], Distribution::Default, &dev);
    let grads = linear::matmul(x.clone(), w.clone()).sum().backward();
    let dx = x.grad(&grads).expect("a gradient reaches the input");
    // d(sum(x·w))/dx = the row sums of w.
    let want = as_vec(w.inner().sum_dim(1).reshape([1, 1024]));
    assert_close(&as_vec(dx), &want, 1024, "input gradient");
}

#[test]
fn the_direct_products_are_exact_on_small_integers() {
    // Integers small enough that every partial sum is exact in f32.
    let (rows, inputs, outputs) = (3, 21, 37);
    let x: Vec<f32> = (0..rows * inputs).map(|i| (i % 7) as f32 - 3.0).collect();
    let w: Vec<f32> = (0..inputs * outputs)
        .map(|i| (i % 5) as f32 - 2.0)
        .collect();
    let y = linear::few_rows_product(&x, &w, [rows, inputs, outputs]);
    // The same matrix stored [out, in].
    let w_t: Vec<f32> = (0..outputs * inputs)
        .map(|i| w[(i % inputs) * outputs + i / inputs])
        .collect();
    let y_t = linear::few_rows_product_transposed(&x, &w_t, [rows, inputs, outputs]);
    for r in 0..rows {
        for o in 0..outputs {
            let want: f32 = (0..inputs)
                .map(|k| x[r * inputs + k] * w[k * outputs + o])
                .sum();
            assert_eq!(y[r * outputs + o], want, "y[{r}, {o}]");
            assert_eq!(y_t[r * outputs + o], want, "transposed y[{r}, {o}]");
        }
    }
}
