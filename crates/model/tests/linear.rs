//! The few-row linear forward pass an agent's decisions take, against burn's `Linear`.

use burn::nn::LinearConfig;
use burn::tensor::{Bool, Device, Distribution, Tensor, TensorData};
use neonav_model::linear;

fn as_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 data")
}

fn assert_close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
            "{what}[{i}]: {g} against {w}"
        );
    }
}

#[test]
fn few_rows_match_burns_linear_with_and_without_bias() {
    let dev = Device::flex();
    for (rows, inputs, outputs, bias) in [
        (1, 64, 48, true),
        (4, 33, 100, false),
        (5, 128, 17, true),
        (8, 16, 512, true),
        // More rows than the direct form takes: burn's own pass, the same numbers.
        (9, 16, 32, true),
    ] {
        let layer = LinearConfig::new(inputs, outputs)
            .with_bias(bias)
            .init(&dev);
        // Half the inputs zero, whole columns of them too, as after a ReLU: the direct form
        // skips the rows of W that only zeros multiply.
        let x = Tensor::<2>::random([rows, inputs], Distribution::Normal(0.0, 1.0), &dev);
        let x = x.clone().clamp_min(0.0).mask_fill(
            Tensor::<2, Bool>::from_data(
                TensorData::new(
                    (0..rows * inputs)
                        .map(|i| i % inputs < inputs / 4)
                        .collect::<Vec<_>>(),
                    [rows, inputs],
                ),
                &dev,
            ),
            0.0,
        );
        let what = format!("[{rows}, {inputs}] · [{inputs}, {outputs}], bias {bias}");
        let ours = as_vec(linear::forward(&layer, x.clone()));
        if rows <= 8 {
            // The same bits as the direct product itself: that path was taken.
            let w = as_vec(layer.weight.val());
            let b = layer
                .bias
                .as_ref()
                .map(|b| b.val().into_data().try_into_vec::<f32>().expect("f32 data"));
            let direct = linear::few_rows_product(
                &as_vec(x.clone()),
                &w,
                b.as_deref(),
                [rows, inputs, outputs],
            );
            assert_eq!(ours, direct, "{what}: not the direct product");
        }
        let theirs = as_vec(layer.forward(x));
        assert_close(&ours, &theirs, &what);
    }
}

#[test]
fn under_autodiff_the_pass_is_burns_and_differentiable() {
    let dev = Device::flex().autodiff();
    let layer = LinearConfig::new(8, 4).init(&dev);
    let x = Tensor::<2>::random([1, 8], Distribution::Default, &dev).require_grad();
    let y = linear::forward(&layer, x.clone());
    let grads = y.sum().backward();
    let dx = x.grad(&grads).expect("a gradient reaches the input");
    // d(sum(xW + b))/dx = the row sums of W.
    let want = as_vec(layer.weight.val().inner().sum_dim(1).reshape([1, 8]));
    assert_close(&as_vec(dx), &want, "input gradient");
}

#[test]
fn the_direct_product_is_exact_on_small_integers() {
    // Integers small enough that every partial sum is exact in f32.
    let (rows, inputs, outputs) = (3, 5, 37);
    let x: Vec<f32> = (0..rows * inputs).map(|i| (i % 7) as f32 - 3.0).collect();
    let w: Vec<f32> = (0..inputs * outputs)
        .map(|i| (i % 5) as f32 - 2.0)
        .collect();
    let b: Vec<f32> = (0..outputs).map(|i| i as f32).collect();
    let y = linear::few_rows_product(&x, &w, Some(&b), [rows, inputs, outputs]);
    for r in 0..rows {
        for o in 0..outputs {
            let want: f32 = b[o]
                + (0..inputs)
                    .map(|k| x[r * inputs + k] * w[k * outputs + o])
                    .sum::<f32>();
            assert_eq!(y[r * outputs + o], want, "y[{r}, {o}]");
        }
    }
}

#[test]
fn the_transposed_product_matches_burns_matmul() {
    let dev = Device::flex();
    // Lengths on both sides of the dot product's sixteen-wide blocks.
    for (rows, inputs, outputs) in [(1, 8192, 64), (5, 37, 20), (8, 16, 3)] {
        let x = Tensor::<2>::random([rows, inputs], Distribution::Normal(0.0, 1.0), &dev);
        let w = Tensor::<2>::random([outputs, inputs], Distribution::Normal(0.0, 1.0), &dev);
        let what = format!("[{rows}, {inputs}] · [{outputs}, {inputs}]ᵀ");
        let ours = as_vec(linear::matmul_transposed(x.clone(), w.clone()));
        let direct = linear::few_rows_product_transposed(
            &as_vec(x.clone()),
            &as_vec(w.clone()),
            [rows, inputs, outputs],
        );
        assert_eq!(ours, direct, "{what}: not the direct product");
        let theirs = as_vec(x.clone().matmul(w.clone().transpose()));
        // Sums of `inputs` unit-variance products, summed in another order: compare to their
        // spread, √inputs.
        let close = |got: &[f32], what: &str| {
            let scale = (inputs as f32).sqrt();
            for (i, (a, b)) in got.iter().zip(&theirs).enumerate() {
                assert!((a - b).abs() <= 1e-5 * scale, "{what}[{i}]: {a} vs {b}");
            }
        };
        close(&ours, &what);
        // A strided right operand takes the other direct form, after a copy.
        let strided = as_vec(linear::matmul(x.clone(), w.clone().transpose()));
        close(&strided, &format!("{what} as x · (wᵀ)"));
    }
}
