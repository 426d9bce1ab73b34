//! Square-kernel 2-D convolution of f32 NCHW images as im2col + one matrix product per chunk
//! of images: the forward pass and both gradients.
//!
//! Why not the backend's routine: on the encoder's stride-2 4×4 convolutions (the `paper`
//! preset's 64→128 layer at batch 360, measured on the 2-core development machine) flex's
//! forward took 325–405 ms and its two gradients (burn's generic ones: the kernel gradient as
//! a convolution with the batch as channels, the input gradient as a transposed convolution)
//! 880–1,060 ms together, where this module takes 185–235 and 570–750 ms (a few runs each).
//! Here every pass is the same shape of work: unfold a few images into a patch matrix
//! (K = C·k·k rows, one column per output position of every image in the chunk), then one
//! GEMM (`gemm`, the crate flex's own matmul uses) of K × O on that matrix. Chunks run in
//! parallel on rayon.
//!
//! Layout: `x` [N, C, H, W], `weight` [O, C, k, k], output [N, O, OH, OW], all contiguous.

mod patches;

use rayon::prelude::*;

use crate::layers::matrix::{MatRef, Scratch, matmul_into};
use patches::{fold_add, gather_channels, scatter_channels, unfold_chunk};

/// Columns of the patch matrix a chunk aims for: wide enough that the GEMM runs at speed,
/// small enough that a chunk's patch matrix stays within a core's cache (1-4 MB for the
/// `paper` preset's layers). 128 to 2,048 measured alike within noise; 256 was a little ahead.
const TARGET_COLUMNS: usize = 256;

/// Batches up to this many images (a decision's five) are split one image per chunk.
const SMALL_BATCH: usize = 8;

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvShape {
    pub batch: usize,
    pub in_channels: usize,
    pub height: usize,
    pub width: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl ConvShape {
    /// `None` when the kernel does not fit the padded image or a size is zero.
    pub fn checked(self) -> Option<Self> {
        let sizes = [
            self.batch,
            self.in_channels,
            self.height,
            self.width,
            self.out_channels,
            self.kernel,
            self.stride,
        ];
        let fits = self.height + 2 * self.padding >= self.kernel
            && self.width + 2 * self.padding >= self.kernel;
        (sizes.iter().all(|&s| s > 0) && fits).then_some(self)
    }

    pub fn out_height(&self) -> usize {
        (self.height + 2 * self.padding - self.kernel) / self.stride + 1
    }

    pub fn out_width(&self) -> usize {
        (self.width + 2 * self.padding - self.kernel) / self.stride + 1
    }

    pub fn input_len(&self) -> usize {
        self.batch * self.image_len()
    }

    pub fn weight_len(&self) -> usize {
        self.out_channels * self.patch_len()
    }

    pub fn output_len(&self) -> usize {
        self.batch * self.out_image_len()
    }

    fn image_len(&self) -> usize {
        self.in_channels * self.height * self.width
    }

    fn out_image_len(&self) -> usize {
        self.out_channels * self.positions()
    }

    /// Rows of the patch matrix: one per (input channel, kernel row, kernel column).
    fn patch_len(&self) -> usize {
        self.in_channels * self.kernel * self.kernel
    }

    /// Output positions of one image.
    fn positions(&self) -> usize {
        self.out_height() * self.out_width()
    }

    fn images_per_chunk(&self) -> usize {
        // A decision's five images go one per chunk: chunks of several (four and one at
        // 8×8, all five at 4×4 with the GEMM split over the threads) kept the threads less
        // busy. Measured on the `paper` encoder, batch 5, 2 threads: faster in 14 of 15
        // paired runs, median 0.89× the time.
        if self.batch <= SMALL_BATCH {
            return 1;
        }
        (TARGET_COLUMNS / self.positions()).clamp(1, self.batch)
    }

    /// Threads for each GEMM: chunks already spread over the pool when there are enough of
    /// them; a small batch (a decision's five images) lets one GEMM use every thread instead.
    fn gemm_parallelism(&self) -> gemm::Parallelism {
        let chunks = self.batch.div_ceil(self.images_per_chunk());
        if chunks >= rayon::current_num_threads() {
            gemm::Parallelism::None
        } else {
            gemm::Parallelism::Rayon(0)
        }
    }

    /// The output coordinates (along one axis of `size` input and `out_size` output pixels)
    /// whose kernel tap `tap` reads inside the image: the input coordinate is
    /// `out · stride + tap − padding`.
    fn valid_outputs(&self, tap: usize, size: usize, out_size: usize) -> std::ops::Range<usize> {
        let first = self.padding.saturating_sub(tap).div_ceil(self.stride);
        let end = if size + self.padding > tap {
            ((size - 1 + self.padding - tap) / self.stride + 1).min(out_size)
        } else {
            0
        };
        first..end.max(first)
    }
}

/// Panics on slices of the wrong length: the callers build them from the shape.
fn check_lengths(s: &ConvShape, lengths: &[(usize, usize)], what: &str) {
    for &(got, want) in lengths {
        assert_eq!(got, want, "{what}: slice length does not match {s:?}");
    }
}

/// What the forward pass does to each value `v` of output channel `o` as it is written:
/// `act(v + bias[o])`, with `act` the identity or a leaky ReLU. Applied while a chunk's product
/// is still in cache, it saves the separate passes over the whole activation that an addition
/// and an activation function cost (four of them forward and backward for burn's leaky ReLU).
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    /// One value per output channel.
    pub bias: Option<&'a [f32]>,
    pub negative_slope: Option<f32>,
}

impl Epilogue<'_> {
    /// Applies the epilogue to an O × `columns` matrix of products (one row per channel).
    fn apply(&self, channels: &mut [f32], columns: usize) {
        if self.bias.is_none() && self.negative_slope.is_none() {
            return;
        }
        for (o, row) in channels.chunks_exact_mut(columns).enumerate() {
            let bias = self.bias.map_or(0.0, |b| b[o]);
            match self.negative_slope {
                Some(slope) => row.iter_mut().for_each(|v| {
                    let t = *v + bias;
                    *v = if t < 0.0 { t * slope } else { t };
                }),
                None => row.iter_mut().for_each(|v| *v += bias),
            }
        }
    }
}

/// The convolution's output with the epilogue applied, [N, O, OH, OW].
pub fn forward(s: &ConvShape, x: &[f32], weight: &[f32], epilogue: Epilogue) -> Vec<f32> {
    check_lengths(
        s,
        &[(x.len(), s.input_len()), (weight.len(), s.weight_len())],
        "forward",
    );
    if let Some(bias) = epilogue.bias {
        check_lengths(s, &[(bias.len(), s.out_channels)], "forward (bias)");
    }
    let kernel = MatRef::new(weight, s.out_channels, s.patch_len());
    let taps = s.taps();
    let chunk = s.images_per_chunk();
    let parallelism = s.gemm_parallelism();
    let mut output = vec![0.0; s.output_len()];
    output
        .par_chunks_mut(chunk * s.out_image_len())
        .zip(x.par_chunks(chunk * s.image_len()))
        .for_each(|(out, images)| {
            let (patches, columns) = unfold_chunk(s, &taps, images);
            let patches = MatRef::new(&patches, s.patch_len(), columns);
            if columns == s.positions() {
                matmul_into(out, kernel, patches, false, parallelism);
                epilogue.apply(out, columns);
            } else {
                let mut channels = Scratch::new(s.out_channels * columns);
                matmul_into(&mut channels, kernel, patches, false, parallelism);
                epilogue.apply(&mut channels, columns);
                scatter_channels(s, &channels, out);
            }
        });
    output
}

/// The epilogue's backward pass, from the gradient at the output [N, O, OH, OW]: the gradient
/// at the product (`None` when it is the output gradient itself, without an activation) and
/// the bias gradient [O]. The leaky ReLU's derivative is read off its output
/// (`activation = Some((output, slope))`): with a positive slope the output is negative
/// exactly where the pre-activation was, so the pre-activation need not be kept.
pub fn epilogue_grad(
    s: &ConvShape,
    out_grad: &[f32],
    activation: Option<(&[f32], f32)>,
) -> (Option<Vec<f32>>, Vec<f32>) {
    check_lengths(s, &[(out_grad.len(), s.output_len())], "epilogue_grad");
    let p = s.positions();
    let channel_sums = |grad: &[f32]| -> Vec<f32> {
        grad.chunks_exact(p)
            .map(|channel| channel.iter().sum::<f32>())
            .collect()
    };
    let add = |mut a: Vec<f32>, b: Vec<f32>| {
        a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
        a
    };
    let zeros = || vec![0.0; s.out_channels];
    let image = s.out_image_len();
    match activation {
        None => {
            let per_image: Vec<Vec<f32>> = out_grad.par_chunks(image).map(channel_sums).collect();
            (None, per_image.into_iter().fold(zeros(), add))
        }
        Some((output, slope)) => {
            check_lengths(s, &[(output.len(), s.output_len())], "epilogue_grad");
            let mut pre = vec![0.0; s.output_len()];
            let bias = pre
                .par_chunks_mut(image)
                .zip(out_grad.par_chunks(image).zip(output.par_chunks(image)))
                .map(|(pre, (grad, output))| {
                    for ((d, g), y) in pre.iter_mut().zip(grad).zip(output) {
                        *d = if *y < 0.0 { g * slope } else { *g };
                    }
                    channel_sums(pre)
                })
                .collect::<Vec<_>>()
                .into_iter()
                .fold(zeros(), add);
            (Some(pre), bias)
        }
    }
}

/// The gradient with respect to the input, [N, C, H, W].
pub fn input_grad(s: &ConvShape, weight: &[f32], out_grad: &[f32]) -> Vec<f32> {
    check_lengths(
        s,
        &[
            (weight.len(), s.weight_len()),
            (out_grad.len(), s.output_len()),
        ],
        "input_grad",
    );
    let kernel_t = MatRef::new(weight, s.out_channels, s.patch_len()).transposed();
    let taps = s.taps();
    let chunk = s.images_per_chunk();
    let parallelism = s.gemm_parallelism();
    let mut grad = vec![0.0; s.input_len()];
    grad.par_chunks_mut(chunk * s.image_len())
        .zip(out_grad.par_chunks(chunk * s.out_image_len()))
        .for_each(|(images, outputs)| {
            let mut scratch = Scratch::new(0);
            let channels = gather_channels(s, outputs, &mut scratch);
            let columns = channels.len() / s.out_channels;
            let mut patches = Scratch::new(s.patch_len() * columns);
            let channels = MatRef::new(channels, s.out_channels, columns);
            matmul_into(&mut patches, kernel_t, channels, false, parallelism);
            let mut scratch = Scratch::new(0);
            for (i, image) in images.chunks_exact_mut(s.image_len()).enumerate() {
                fold_add(
                    s,
                    &taps,
                    &patches,
                    columns,
                    i * s.positions(),
                    &mut scratch,
                    image,
                );
            }
        });
    grad
}

/// The gradient with respect to the kernel, [O, C, k, k].
pub fn weight_grad(s: &ConvShape, x: &[f32], out_grad: &[f32]) -> Vec<f32> {
    check_lengths(
        s,
        &[(x.len(), s.input_len()), (out_grad.len(), s.output_len())],
        "weight_grad",
    );
    let taps = s.taps();
    let chunk = s.images_per_chunk();
    let parallelism = s.gemm_parallelism();
    // One contiguous group of chunks per thread, each summed in order and the groups added
    // in order: the same additions on every run with the same threads, where rayon's
    // adaptive splitting of a fold and reduce changes them from run to run.
    let chunks = s.batch.div_ceil(chunk);
    let group = chunks.div_ceil(rayon::current_num_threads().max(1)).max(1) * chunk;
    let per_group: Vec<Vec<f32>> = x
        .par_chunks(group * s.image_len())
        .zip(out_grad.par_chunks(group * s.out_image_len()))
        .map(|(group_images, group_outputs)| {
            let mut acc = vec![0.0; s.weight_len()];
            let pieces = group_images
                .chunks(chunk * s.image_len())
                .zip(group_outputs.chunks(chunk * s.out_image_len()));
            for (images, outputs) in pieces {
                let (patches, columns) = unfold_chunk(s, &taps, images);
                let mut scratch = Scratch::new(0);
                let channels = gather_channels(s, outputs, &mut scratch);
                let channels = MatRef::new(channels, s.out_channels, columns);
                let patches_t = MatRef::new(&patches, s.patch_len(), columns).transposed();
                matmul_into(&mut acc, channels, patches_t, true, parallelism);
            }
            acc
        })
        .collect();
    per_group
        .into_iter()
        .reduce(|mut a, b| {
            a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
            a
        })
        .unwrap_or_else(|| vec![0.0; s.weight_len()])
}
