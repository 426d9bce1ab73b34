//! The network's building blocks and the kernels under them. The convolutions run on this
//! crate's own im2col kernels on the CPU (see `im2col` for why), and so does the GRU's
//! recurrence in training (`recurrence`); the rest is burn.

pub mod conv;
pub mod encoder;
pub mod gru;
pub mod im2col;
pub mod init;
pub mod linear;
pub(crate) mod matrix;
pub mod recurrence;
pub mod spectral_norm;

use burn::backend::Flex;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::flex::FlexTensor;
use burn::tensor::TensorData;

/// The autodiff backend this crate's own differentiable operations register with.
pub(crate) type Differentiable = Autodiff<Flex, NoCheckpointing>;

/// A contiguous flex tensor's f32 values (callers pass `to_contiguous` tensors: free for a
/// contiguous one, a copy for a strided gradient).
pub(crate) fn f32_values(t: &FlexTensor) -> &[f32] {
    // The dtype was checked before the operation was entered, and gradients keep it.
    t.as_slice::<f32>()
        .unwrap_or_else(|| panic!("f32 tensors expected"))
}

pub(crate) fn flex_tensor(values: Vec<f32>, dims: impl Into<Vec<usize>>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, dims.into()))
}
