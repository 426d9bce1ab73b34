//! A linear layer's forward pass for the few rows an agent's decision has.
//!
//! burn's `Linear` computes x·W (W stored [in, out]) with one matrix routine whatever the
//! shape. For a single row that routine runs on one thread at one useful lane per vector
//! register, and a decision from cached features is nothing but such products: about 35 MB
//! of `paper` weights read for a handful of numbers. Here, on flex without autodiff (how an
//! agent runs), few rows take a direct accumulation instead: y += x_k · W[k, ·] over the
//! rows of W, which reads W once, contiguously, split by output columns over the threads,
//! and skips the rows of W whose input is zero in every row of x (after a ReLU, about half of
//! them). The same holds for the encoder's last convolution (a 16 MB kernel applied as one
//! product) and the spectral norm's σ = uᵀWv. Anything else, and training, goes through
//! burn's own operations.

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::nn::Linear;
use burn::tensor::{DType, Tensor, TensorData};
use rayon::prelude::*;

/// Inputs of at most this many rows take the direct form: a decision's one row, the
/// fusion's four views, the encoder's five images.
const FEW_ROWS: usize = 8;

/// `layer.forward(x)` for x [rows, in].
pub fn forward(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    let bias = layer.bias.as_ref().map(|b| b.val());
    direct(&x, &layer.weight.val(), bias.as_ref(), Layout::InOut)
        .unwrap_or_else(|| layer.forward(x))
}

/// x · w for w [in, out].
pub fn matmul(x: Tensor<2>, w: Tensor<2>) -> Tensor<2> {
    direct(&x, &w, None, Layout::InOut).unwrap_or_else(|| x.matmul(w))
}

/// x · wᵀ for w [out, in] (a kernel stored output-major, as a convolution's is).
pub fn matmul_transposed(x: Tensor<2>, w: Tensor<2>) -> Tensor<2> {
    direct(&x, &w, None, Layout::OutIn).unwrap_or_else(|| x.matmul(w.transpose()))
}

/// How a weight matrix is stored.
#[derive(Clone, Copy, PartialEq)]
enum Layout {
    /// [in, out], as burn's `Linear` keeps it.
    InOut,
    /// [out, in].
    OutIn,
}

/// The direct form, when it applies: few rows, f32, flex without autodiff.
fn direct(
    x: &Tensor<2>,
    w: &Tensor<2>,
    bias: Option<&Tensor<1>>,
    layout: Layout,
) -> Option<Tensor<2>> {
    let [rows, inputs] = x.dims();
    let [outputs, weight_inputs] = match (layout, w.dims()) {
        (Layout::InOut, [i, o]) => [o, i],
        (Layout::OutIn, [o, i]) => [o, i],
    };
    let f32_inputs = x.dtype() == DType::F32
        && w.dtype() == DType::F32
        && bias.is_none_or(|b| b.dtype() == DType::F32 && b.dims() == [outputs]);
    if rows > FEW_ROWS || x.device().is_autodiff() || !f32_inputs || weight_inputs != inputs {
        return None;
    }
    let flex = |t: Tensor<2>| {
        t.try_into_primitive::<Flex>()
            .ok()
            .map(|t| t.to_contiguous())
    };
    let (x, w) = (flex(x.clone())?, flex(w.clone())?);
    let bias = match bias {
        Some(b) => Some(b.clone().try_into_primitive::<Flex>().ok()?.to_contiguous()),
        None => None,
    };
    let (x, w) = (x.as_slice::<f32>()?, w.as_slice::<f32>()?);
    let bias = bias.as_ref().and_then(FlexTensor::as_slice::<f32>);
    let dims = [rows, inputs, outputs];
    let y = match layout {
        Layout::InOut => few_rows_product(x, w, bias, dims),
        Layout::OutIn => {
            let mut y = few_rows_product_transposed(x, w, dims);
            if let Some(bias) = bias {
                for row in y.chunks_exact_mut(outputs) {
                    row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
                }
            }
            y
        }
    };
    let y = FlexTensor::from_data(TensorData::new(y, [rows, outputs]));
    Some(Tensor::from_primitive::<Flex>(y))
}

/// x [rows, in] · wᵀ for w [out, in]: one dot product per output, each row of w read once
/// for every row of x, outputs split over the threads.
pub fn few_rows_product_transposed(
    x: &[f32],
    w: &[f32],
    [rows, inputs, outputs]: [usize; 3],
) -> Vec<f32> {
    assert!(
        x.len() == rows * inputs && w.len() == inputs * outputs,
        "few_rows_product_transposed: operands do not match [{rows}, {inputs}] · [{outputs}, {inputs}]ᵀ"
    );
    if rows == 0 || outputs == 0 {
        return Vec::new();
    }
    // outputs × rows, transposed into place at the end.
    let per_output: Vec<f32> = w
        .par_chunks(inputs.max(1))
        .flat_map_iter(|w_row| {
            x.chunks_exact(inputs.max(1))
                .map(move |x_row| dot(x_row, w_row))
        })
        .collect();
    let mut y = vec![0.0f32; rows * outputs];
    for (o, values) in per_output.chunks_exact(rows).enumerate() {
        for (r, v) in values.iter().enumerate() {
            y[r * outputs + o] = *v;
        }
    }
    y
}

/// Σ a·b with sixteen independent partial sums, so that it vectorises (a single running sum
/// would fix the order of every addition and keep it scalar).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut partial = [0.0f32; 16];
    let (a_chunks, b_chunks) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = a_chunks
        .remainder()
        .iter()
        .zip(b_chunks.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (a, b) in a_chunks.zip(b_chunks) {
        for i in 0..16 {
            partial[i] += a[i] * b[i];
        }
    }
    partial.iter().sum::<f32>() + tail
}

/// x [rows, in] · w [in, out] + bias, accumulated row of w by row of w.
pub fn few_rows_product(
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    [rows, inputs, outputs]: [usize; 3],
) -> Vec<f32> {
    assert!(
        x.len() == rows * inputs
            && w.len() == inputs * outputs
            && bias.is_none_or(|b| b.len() == outputs),
        "few_rows_product: operands do not match [{rows}, {inputs}] · [{inputs}, {outputs}]"
    );
    if rows == 0 || outputs == 0 {
        return Vec::new();
    }
    // Column blocks of whole cache lines, one per thread.
    let threads = rayon::current_num_threads().max(1);
    let width = outputs.div_ceil(threads).next_multiple_of(16);
    let starts: Vec<usize> = (0..outputs).step_by(width).collect();
    let blocks: Vec<(std::ops::Range<usize>, Vec<f32>)> = starts
        .into_par_iter()
        .map(|start| {
            let columns = start..(start + width).min(outputs);
            let n = columns.len();
            let mut block = vec![0.0f32; rows * n];
            if let Some(bias) = bias {
                for row in block.chunks_exact_mut(n) {
                    row.copy_from_slice(&bias[columns.clone()]);
                }
            }
            for k in 0..inputs {
                let column = (0..rows).map(|r| x[r * inputs + k]);
                if column.clone().all(|v| v == 0.0) {
                    continue;
                }
                let w_row = &w[k * outputs..][columns.clone()];
                for (row, xv) in block.chunks_exact_mut(n).zip(column) {
                    for (acc, wv) in row.iter_mut().zip(w_row) {
                        *acc += xv * wv;
                    }
                }
            }
            (columns, block)
        })
        .collect();
    let mut y = vec![0.0f32; rows * outputs];
    for (columns, block) in blocks {
        let n = columns.len();
        for (y_row, part) in y.chunks_exact_mut(outputs).zip(block.chunks_exact(n)) {
            y_row[columns.clone()].copy_from_slice(part);
        }
    }
    y
}
