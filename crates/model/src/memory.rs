//! The recurrent state unrolled over a training batch.
//!
//! A batch of a recurrent model is made of segments: runs of consecutive steps of one
//! trajectory, laid one after the other in the batch's rows. Each segment starts from the
//! state the acting policy carried into its first step (stored with the step by whoever
//! acted: the collector, a worker), so that a segment taken from the middle of an episode
//! is trained from where the episode was, and gradients stop there (truncated
//! back-propagation through time). Inside a segment a new episode may begin; the state is
//! zeroed before such a step.
//!
//! The unroll runs time-major: at step t, one GRU call for every segment still running.
//! Segments are sorted longest first, so those still running are a prefix of the state
//! tensor and each step narrows and concatenates instead of scattering. The cell's input
//! projection is applied to every row at once before the steps; on flex the steps then run as
//! one operation (`layers::recurrence`), elsewhere as burn's operations.

use std::sync::Arc;

use burn::tensor::{Device, Int, Tensor, TensorData};

use crate::error::{ModelError, Result};
use crate::layers::gru::GruCell;
use crate::layers::recurrence::{Schedule, recurrence};

/// One segment of a batch, in row order.
#[derive(Debug, Clone, Copy)]
pub struct SegmentRows<'a> {
    /// The state before the first step (`None`: zeros).
    pub initial: Option<&'a [f32]>,
    /// Per step, whether an episode begins there (the state is zeroed before it).
    pub episode_starts: &'a [bool],
}

/// How a batch's rows form segments, ready for [`unroll`].
#[derive(Debug, Clone)]
pub struct Sequences {
    /// The state before each segment's first step, longest segment first, [S, H].
    initial: Tensor<2>,
    /// Per time step: the batch rows of the segments still running, and 1 (carry) or 0
    /// (an episode begins: reset) for each of them as a column [n_t, 1].
    steps: Vec<(Tensor<1, Int>, Tensor<2>)>,
    /// For each batch row, its place in the outputs concatenated time step by time step.
    order: Tensor<1, Int>,
    /// The same layout as plain indices, for `layers::recurrence` (and the row count).
    schedule: Arc<Schedule>,
}

impl Sequences {
    /// The layout of `segments` (rows consecutive, in order) with states of `width`.
    pub fn new(segments: &[SegmentRows<'_>], width: usize, device: &Device) -> Result<Self> {
        if segments.is_empty() {
            return Err(ModelError::Data(
                "a recurrent batch needs at least one segment".into(),
            ));
        }
        let mut first_row = Vec::with_capacity(segments.len());
        let mut rows = 0usize;
        for segment in segments {
            if segment.episode_starts.is_empty() {
                return Err(ModelError::Data(
                    "a segment of the batch has no steps".into(),
                ));
            }
            if let Some(state) = segment.initial
                && state.len() != width
            {
                return Err(ModelError::Data(format!(
                    "a segment's recurrent state has {} values, the network's has {width}",
                    state.len()
                )));
            }
            first_row.push(rows);
            rows += segment.episode_starts.len();
        }
        let mut by_length: Vec<usize> = (0..segments.len()).collect();
        by_length.sort_by_key(|&s| std::cmp::Reverse(segments[s].episode_starts.len()));
        let mut initial = Vec::with_capacity(segments.len() * width);
        for &s in &by_length {
            let seg = &segments[s];
            match seg.initial {
                Some(state) if !seg.episode_starts[0] => initial.extend_from_slice(state),
                _ => initial.extend(std::iter::repeat_n(0.0, width)),
            }
        }
        let longest = by_length
            .first()
            .map_or(0, |&s| segments[s].episode_starts.len());
        let mut order = vec![0i64; rows];
        let mut placed = 0i64;
        let mut steps = Vec::with_capacity(longest);
        let mut schedule_steps = Vec::with_capacity(longest);
        for t in 0..longest {
            let running: Vec<usize> = by_length
                .iter()
                .copied()
                .take_while(|&s| segments[s].episode_starts.len() > t)
                .collect();
            let mut batch_rows = Vec::with_capacity(running.len());
            let mut keep = Vec::with_capacity(running.len());
            for &s in &running {
                let row = first_row[s] + t;
                batch_rows.push(row as i64);
                keep.push(if segments[s].episode_starts[t] {
                    0.0
                } else {
                    1.0
                });
                order[row] = placed;
                placed += 1;
            }
            let n = running.len();
            schedule_steps.push(
                batch_rows
                    .iter()
                    .zip(&keep)
                    .map(|(&row, &keep)| (row as usize, keep))
                    .collect(),
            );
            steps.push((
                Tensor::<1, Int>::from_data(TensorData::new(batch_rows, [n]), device),
                Tensor::<2>::from_data(TensorData::new(keep, [n, 1]), device),
            ));
        }
        let schedule = Arc::new(Schedule {
            width,
            rows,
            initial: initial.clone(),
            steps: schedule_steps,
        });
        Ok(Self {
            initial: Tensor::from_data(TensorData::new(initial, [segments.len(), width]), device),
            steps,
            order: Tensor::from_data(TensorData::new(order, [rows]), device),
            schedule,
        })
    }

    /// Rows of the batch this layout covers.
    pub fn rows(&self) -> usize {
        self.schedule.rows
    }
}

/// The state after every row's step, [N, H], from the cell's inputs per row [N, I].
pub fn unroll(cell: &GruCell, inputs: Tensor<2>, sequences: &Sequences) -> Tensor<2> {
    let projected = cell.input.forward(inputs);
    recurrence(projected.clone(), &cell.hidden, &sequences.schedule)
        .unwrap_or_else(|| unroll_projected_stepwise(cell, projected, sequences))
}

/// `unroll` in burn's operations, a step at a time, on any backend.
pub fn unroll_stepwise(cell: &GruCell, inputs: Tensor<2>, sequences: &Sequences) -> Tensor<2> {
    unroll_projected_stepwise(cell, cell.input.forward(inputs), sequences)
}

/// The steps from the input projection of every row [N, 3H].
fn unroll_projected_stepwise(
    cell: &GruCell,
    inputs: Tensor<2>,
    sequences: &Sequences,
) -> Tensor<2> {
    let mut state = sequences.initial.clone();
    let segments = state.dims()[0];
    let mut outputs = Vec::with_capacity(sequences.steps.len());
    for (rows, keep) in &sequences.steps {
        let running = rows.dims()[0];
        let x = inputs.clone().select(0, rows.clone());
        let carried = state.clone().narrow(0, 0, running) * keep.clone();
        let next = cell.forward_projected(x, carried);
        outputs.push(next.clone());
        state = if running < segments {
            Tensor::cat(vec![next, state.narrow(0, running, segments - running)], 0)
        } else {
            next
        };
    }
    Tensor::cat(outputs, 0).select(0, sequences.order.clone())
}
