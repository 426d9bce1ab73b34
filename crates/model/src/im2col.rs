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

use rayon::prelude::*;

/// Columns of the patch matrix a chunk aims for: wide enough that the GEMM runs at speed,
/// small enough that a chunk's patch matrix stays within a core's cache (1-4 MB for the
/// `paper` preset's layers). 128 to 2,048 measured alike within noise; 256 was a little ahead.
const TARGET_COLUMNS: usize = 256;

/// Batches up to this many images (a decision's five) are split one image per chunk.
const SMALL_BATCH: usize = 8;

thread_local! {
    /// Buffers a thread has used and may reuse: a training step runs the same shapes again and
    /// again, and a fresh multi-megabyte buffer costs page faults and zeroing every time.
    static SPARE_BUFFERS: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A buffer of `len` values from the thread's spares, returned to them on drop. Its contents
/// are unspecified (whatever a previous use left, zeros where it grew): users overwrite it.
struct Scratch(Vec<f32>);

impl Scratch {
    fn new(len: usize) -> Self {
        // `try_with`/`try_borrow_mut` rather than panicking: a thread being torn down, or a
        // borrow that is somehow live, just allocates.
        let spare = SPARE_BUFFERS
            .try_with(|spares| spares.try_borrow_mut().ok().and_then(|mut s| s.pop()))
            .ok()
            .flatten();
        let mut buffer = spare.unwrap_or_default();
        buffer.resize(len, 0.0);
        Scratch(buffer)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buffer = std::mem::take(&mut self.0);
        let _ = SPARE_BUFFERS.try_with(|spares| {
            if let Ok(mut spares) = spares.try_borrow_mut() {
                // A few per thread cover every buffer of one pass.
                if spares.len() < 4 {
                    spares.push(buffer);
                }
            }
        });
    }
}

impl std::ops::Deref for Scratch {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl std::ops::DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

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

/// A row-major matrix view inside a slice, with an explicit row stride (a transposed view
/// swaps the strides).
#[derive(Clone, Copy)]
struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    fn transposed(self) -> Self {
        MatRef {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    /// Every element the view addresses lies inside its slice.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// dst (rows × cols, row-major, contiguous) = lhs · rhs, or += when `accumulate`.
fn matmul_into(
    dst: &mut [f32],
    lhs: MatRef,
    rhs: MatRef,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert!(
        rhs.rows == k && dst.len() == m * n && lhs.in_bounds() && rhs.in_bounds(),
        "matmul_into: mismatched operands"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the assertion above keeps every address gemm forms (row · row_stride + col ·
    // col_stride for rows < m, cols < n, inner < k) inside the three slices, and `dst` is
    // borrowed mutably, so it aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Each input row split by column phase, so that a kernel tap's reads along a row are one
/// contiguous run: phase r of row (c, y) holds x[c, y, r], x[c, y, r + stride], …, in
/// `phase_len` slots. With stride 1 the image itself is already in this layout.
fn phase_len(s: &ConvShape) -> usize {
    s.width.div_ceil(s.stride)
}

fn split_phases(s: &ConvShape, image: &[f32], phased: &mut Vec<f32>) {
    let (stride, len) = (s.stride, phase_len(s));
    phased.clear();
    phased.resize(s.in_channels * s.height * stride * len, 0.0);
    for (src, dst) in image
        .chunks_exact(s.width)
        .zip(phased.chunks_exact_mut(stride * len))
    {
        if stride == 2 {
            // The encoder's stride: a plain deinterleave, which vectorises.
            let (even, odd) = dst.split_at_mut(len);
            for (pair, (e, o)) in src.chunks_exact(2).zip(even.iter_mut().zip(odd.iter_mut())) {
                *e = pair[0];
                *o = pair[1];
            }
            if s.width % 2 == 1 {
                even[len - 1] = src[s.width - 1];
            }
            continue;
        }
        for (phase, dst) in dst.chunks_exact_mut(len).enumerate() {
            for (d, value) in dst.iter_mut().zip(src[phase..].iter().step_by(stride)) {
                *d = *value;
            }
        }
    }
}

/// The inverse of [`split_phases`], adding onto `image`.
fn merge_phases_add(s: &ConvShape, phased: &[f32], image: &mut [f32]) {
    let (stride, len) = (s.stride, phase_len(s));
    for (dst, src) in image
        .chunks_exact_mut(s.width)
        .zip(phased.chunks_exact(stride * len))
    {
        for (phase, src) in src.chunks_exact(len).enumerate() {
            for (value, s) in dst[phase..].iter_mut().step_by(stride).zip(src) {
                *value += s;
            }
        }
    }
}

/// Where kernel tap (ky, kx) of channel c reads for output row `y`, in the phased layout:
/// the start of a run of `cols.len()` values that fill output columns `cols`.
struct Tap {
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    /// Offset of the run of output row `rows.start`; row y's is `row_step` per row further.
    start: usize,
    row_step: usize,
}

impl Tap {
    fn run_start(&self, y: usize) -> usize {
        self.start + (y - self.rows.start) * self.row_step
    }
}

impl ConvShape {
    /// Every kernel tap, indexed by its row of the patch matrix: (channel, kernel row, kernel
    /// column) in row-major order. Computed once per pass: the divisions behind each tap cost
    /// more than copying a short run, and every image of a batch shares them.
    fn taps(&self) -> Vec<Tap> {
        let k = self.kernel;
        (0..self.patch_len())
            .map(|row| self.tap(row / (k * k), row / k % k, row % k))
            .collect()
    }

    fn tap(&self, c: usize, ky: usize, kx: usize) -> Tap {
        let (stride, len) = (self.stride, phase_len(self));
        let rows = self.valid_outputs(ky, self.height, self.out_height());
        let cols = self.valid_outputs(kx, self.width, self.out_width());
        // First input row and column read (meaningful only when the ranges are not empty).
        let iy = (rows.start * stride + ky).saturating_sub(self.padding);
        let ix = (cols.start * stride + kx).saturating_sub(self.padding);
        let row_len = stride * len;
        Tap {
            start: (c * self.height + iy) * row_len + (ix % stride) * len + ix / stride,
            row_step: stride * row_len,
            rows,
            cols,
        }
    }
}

/// `dst = src` for the short runs of the deep layers (4 to 16 values), where a call to
/// `memcpy` costs more than the copy.
#[inline(always)]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    let n = dst.len();
    if n > 16 {
        dst.copy_from_slice(src);
        return;
    }
    // Fixed-size pieces compile to vector moves; a loop over the values would not.
    let mut i = 0;
    while i + 8 <= n {
        dst[i..i + 8].copy_from_slice(&src[i..i + 8]);
        i += 8;
    }
    if i + 4 <= n {
        dst[i..i + 4].copy_from_slice(&src[i..i + 4]);
        i += 4;
    }
    while i < n {
        dst[i] = src[i];
        i += 1;
    }
}

#[inline(always)]
fn zero_run(dst: &mut [f32]) {
    if dst.len() <= 16 {
        for d in dst {
            *d = 0.0;
        }
    } else {
        dst.fill(0.0);
    }
}

/// Writes image `image`'s patches into columns `first_column..first_column + positions` of
/// the patch matrix `patches` (patch_len rows, `columns` wide).
fn unfold(
    s: &ConvShape,
    taps: &[Tap],
    image: &[f32],
    scratch: &mut Vec<f32>,
    patches: &mut [f32],
    columns: usize,
    first_column: usize,
) {
    let phased = if s.stride == 1 {
        image
    } else {
        split_phases(s, image, scratch);
        scratch.as_slice()
    };
    let ow = s.out_width();
    for (row, tap) in taps.iter().enumerate() {
        let dst = &mut patches[row * columns + first_column..][..s.positions()];
        for (y, dst_row) in dst.chunks_exact_mut(ow).enumerate() {
            if !tap.rows.contains(&y) || tap.cols.is_empty() {
                zero_run(dst_row);
                continue;
            }
            let src = &phased[tap.run_start(y)..][..tap.cols.len()];
            zero_run(&mut dst_row[..tap.cols.start]);
            copy_run(&mut dst_row[tap.cols.clone()], src);
            zero_run(&mut dst_row[tap.cols.end..]);
        }
    }
}

/// The transpose of [`unfold`]: adds each patch entry back onto the pixel it came from.
fn fold_add(
    s: &ConvShape,
    taps: &[Tap],
    patches: &[f32],
    columns: usize,
    first_column: usize,
    scratch: &mut Vec<f32>,
    image: &mut [f32],
) {
    let phased: &mut [f32] = if s.stride == 1 {
        image
    } else {
        scratch.clear();
        scratch.resize(s.in_channels * s.height * s.stride * phase_len(s), 0.0);
        scratch.as_mut_slice()
    };
    let ow = s.out_width();
    for (row, tap) in taps.iter().enumerate() {
        if tap.cols.is_empty() {
            continue;
        }
        let src = &patches[row * columns + first_column..][..s.positions()];
        for y in tap.rows.clone() {
            let src_row = &src[y * ow..][tap.cols.clone()];
            let dst = &mut phased[tap.run_start(y)..][..tap.cols.len()];
            dst.iter_mut().zip(src_row).for_each(|(d, v)| *d += v);
        }
    }
    if s.stride != 1 {
        merge_phases_add(s, scratch, image);
    }
}

/// The patch matrix of a chunk of images: patch_len × (images · positions).
fn unfold_chunk(s: &ConvShape, taps: &[Tap], images: &[f32]) -> (Scratch, usize) {
    let count = images.len() / s.image_len();
    let columns = count * s.positions();
    let mut patches = Scratch::new(s.patch_len() * columns);
    let mut scratch = Scratch::new(0);
    for (i, image) in images.chunks_exact(s.image_len()).enumerate() {
        unfold(
            s,
            taps,
            image,
            &mut scratch,
            &mut patches,
            columns,
            i * s.positions(),
        );
    }
    (patches, columns)
}

/// Output-gradient rows of a chunk as one O × (images · positions) matrix: per image they are
/// O × positions blocks, so a chunk of one image needs no copy.
fn gather_channels<'a>(s: &ConvShape, outputs: &'a [f32], scratch: &'a mut Vec<f32>) -> &'a [f32] {
    let count = outputs.len() / s.out_image_len();
    if count == 1 {
        return outputs;
    }
    let (p, columns) = (s.positions(), count * s.positions());
    scratch.resize(s.out_channels * columns, 0.0);
    for (i, image) in outputs.chunks_exact(s.out_image_len()).enumerate() {
        for (o, src) in image.chunks_exact(p).enumerate() {
            scratch[o * columns + i * p..][..p].copy_from_slice(src);
        }
    }
    scratch
}

/// The inverse of [`gather_channels`].
fn scatter_channels(s: &ConvShape, channels: &[f32], outputs: &mut [f32]) {
    let count = outputs.len() / s.out_image_len();
    let (p, columns) = (s.positions(), count * s.positions());
    for (i, image) in outputs.chunks_exact_mut(s.out_image_len()).enumerate() {
        for (o, dst) in image.chunks_exact_mut(p).enumerate() {
            dst.copy_from_slice(&channels[o * columns + i * p..][..p]);
        }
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
