//! Products of a few rows with a large weight matrix, as acting computes them.
//!
//! burn's matrix routine runs a product with one or a few rows on one thread. Two such
//! products in a full decision read large matrices: the encoder's last convolution (a 16 MB
//! kernel applied to five images as one product) and the spectral norm's σ = uᵀWv (up to 8 MB
//! per layer). Here, on flex without autodiff (how an agent runs), they take a direct form
//! instead that reads the matrix once, contiguously, split over the threads, and (for x·w)
//! skips the rows of w whose input is zero in every row of x. Smaller matrices, and training,
//! go through burn's own operations: waking the thread pool for each product costs more
//! than it saves there. A decision from cached features uses the same one-row products
//! through `crate::acting::decision`, which hands the whole decision to the pool at once.

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::tensor::{DType, Tensor, TensorData};
use rayon::prelude::*;

/// Inputs of at most this many rows take the direct form (σ's one row, a decision's five
/// images).
const FEW_ROWS: usize = 8;

/// Weights (values) from which the direct form is taken, split over the threads. Waking
/// the pool costs tens of microseconds here, more than reading a smaller matrix on one
/// thread, and on one thread burn's routine is as fast: measured, the `small` preset's cached
/// decision took 0.37 ms with every layer in the direct form against 0.17 ms with none.
const PARALLEL_WEIGHTS: usize = 1 << 20;

/// Whether a product of `rows` rows with an `inputs` × `outputs` weight takes the direct form
/// (given flex without autodiff and f32).
pub fn takes_direct_form(rows: usize, inputs: usize, outputs: usize) -> bool {
    rows <= FEW_ROWS && threads_for(inputs * outputs) > 1
}

fn threads_for(weights: usize) -> usize {
    if weights >= PARALLEL_WEIGHTS {
        rayon::current_num_threads().max(1)
    } else {
        1
    }
}

/// x · w for w [in, out].
pub fn matmul(x: Tensor<2>, w: Tensor<2>) -> Tensor<2> {
    direct(&x, &w, Layout::InOut).unwrap_or_else(|| x.matmul(w))
}

/// x · wᵀ for w [out, in] (a kernel stored output-major, as a convolution's is).
pub fn matmul_transposed(x: Tensor<2>, w: Tensor<2>) -> Tensor<2> {
    direct(&x, &w, Layout::OutIn).unwrap_or_else(|| x.matmul(w.transpose()))
}

/// How a weight matrix is stored.
#[derive(Clone, Copy, PartialEq)]
enum Layout {
    /// [in, out].
    InOut,
    /// [out, in].
    OutIn,
}

/// The direct form, when it applies: few rows, f32, flex without autodiff.
fn direct(x: &Tensor<2>, w: &Tensor<2>, layout: Layout) -> Option<Tensor<2>> {
    let [rows, inputs] = x.dims();
    let [outputs, weight_inputs] = match (layout, w.dims()) {
        (Layout::InOut, [i, o]) => [o, i],
        (Layout::OutIn, [o, i]) => [o, i],
    };
    let f32_inputs = x.dtype() == DType::F32 && w.dtype() == DType::F32;
    if !takes_direct_form(rows, inputs, outputs)
        || x.device().is_autodiff()
        || !f32_inputs
        || weight_inputs != inputs
    {
        return None;
    }
    let flex = |t: Tensor<2>| {
        t.try_into_primitive::<Flex>()
            .ok()
            .map(|t| t.to_contiguous())
    };
    let (x, w) = (flex(x.clone())?, flex(w.clone())?);
    let (x, w) = (x.as_slice::<f32>()?, w.as_slice::<f32>()?);
    let dims = [rows, inputs, outputs];
    let y = match layout {
        Layout::InOut => few_rows_product(x, w, dims),
        Layout::OutIn => few_rows_product_transposed(x, w, dims),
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
    let parallel = threads_for(inputs * outputs) > 1;
    transposed_product(x, w, [rows, inputs, outputs], parallel)
}

/// `few_rows_product_transposed` with the caller's choice of splitting over the threads.
pub(crate) fn transposed_product(
    x: &[f32],
    w: &[f32],
    [rows, inputs, outputs]: [usize; 3],
    parallel: bool,
) -> Vec<f32> {
    assert!(
        x.len() == rows * inputs && w.len() == inputs * outputs,
        "few_rows_product_transposed: operands do not match [{rows}, {inputs}] · [{outputs}, {inputs}]ᵀ"
    );
    if rows == 0 || outputs == 0 {
        return Vec::new();
    }
    let dots = |w_row: &[f32]| {
        x.chunks_exact(inputs.max(1))
            .map(|x_row| dot(x_row, w_row))
            .collect::<Vec<_>>()
    };
    if rows == 1 {
        return if parallel {
            w.par_chunks(inputs.max(1))
                .map(|w_row| dot(x, w_row))
                .collect()
        } else {
            w.chunks(inputs.max(1)).map(|w_row| dot(x, w_row)).collect()
        };
    }
    // outputs × rows, transposed into place at the end.
    let per_output: Vec<f32> = if parallel {
        w.par_chunks(inputs.max(1)).flat_map_iter(dots).collect()
    } else {
        w.chunks(inputs.max(1)).flat_map(dots).collect()
    };
    let mut y = vec![0.0f32; rows * outputs];
    for (o, values) in per_output.chunks_exact(rows).enumerate() {
        for (r, v) in values.iter().enumerate() {
            y[r * outputs + o] = *v;
        }
    }
    y
}

/// Σ a·b. On x86-64 with AVX2 (detected at run time) the same loop is compiled for it: the
/// baseline build has only SSE2, half the width, and a decision's products are bounded by
/// how fast the weights stream through.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { dot_avx2(a, b) };
    }
    dot_portable(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_portable(a, b)
}

/// Thirty-two independent partial sums, so that the loop vectorises and its additions do
/// not wait on each other (a single running sum fixes the order of every addition and keeps
/// it scalar).
#[inline(always)]
fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 32;
    let mut partial = [0.0f32; LANES];
    let (a_chunks, b_chunks) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = a_chunks
        .remainder()
        .iter()
        .zip(b_chunks.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (a, b) in a_chunks.zip(b_chunks) {
        for i in 0..LANES {
            partial[i] += a[i] * b[i];
        }
    }
    partial.iter().sum::<f32>() + tail
}

/// x [rows, in] · w [in, out], accumulated row of w by row of w.
pub fn few_rows_product(x: &[f32], w: &[f32], [rows, inputs, outputs]: [usize; 3]) -> Vec<f32> {
    assert!(
        x.len() == rows * inputs && w.len() == inputs * outputs,
        "few_rows_product: operands do not match [{rows}, {inputs}] · [{inputs}, {outputs}]"
    );
    if rows == 0 || outputs == 0 {
        return Vec::new();
    }
    // Column blocks of whole cache lines, one per thread.
    let threads = threads_for(inputs * outputs);
    let width = outputs.div_ceil(threads).next_multiple_of(16);
    let starts: Vec<usize> = (0..outputs).step_by(width).collect();
    let block = |start: usize| {
        let columns = start..(start + width).min(outputs);
        let n = columns.len();
        let mut block = vec![0.0f32; rows * n];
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
    };
    let blocks: Vec<(std::ops::Range<usize>, Vec<f32>)> = if threads > 1 {
        starts.into_par_iter().map(block).collect()
    } else {
        starts.into_iter().map(block).collect()
    };
    let mut y = vec![0.0f32; rows * outputs];
    for (columns, block) in blocks {
        let n = columns.len();
        for (y_row, part) in y.chunks_exact_mut(outputs).zip(block.chunks_exact(n)) {
            y_row[columns.clone()].copy_from_slice(part);
        }
    }
    y
}
