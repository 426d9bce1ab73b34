//! Between images and the patch matrix: `unfold` writes each output position's receptive
//! field as a column (through a phased copy of the image when the stride is above 1, so
//! that every kernel tap reads one contiguous run), `fold_add` adds columns back onto the
//! pixels they came from, and `gather_channels`/`scatter_channels` move output channels
//! between per-image blocks and one matrix for a chunk.

use super::ConvShape;
use crate::layers::matrix::Scratch;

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
pub(super) struct Tap {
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
    pub(super) fn taps(&self) -> Vec<Tap> {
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
pub(super) fn fold_add(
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
pub(super) fn unfold_chunk(s: &ConvShape, taps: &[Tap], images: &[f32]) -> (Scratch, usize) {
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
pub(super) fn gather_channels<'a>(
    s: &ConvShape,
    outputs: &'a [f32],
    scratch: &'a mut Vec<f32>,
) -> &'a [f32] {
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
pub(super) fn scatter_channels(s: &ConvShape, channels: &[f32], outputs: &mut [f32]) {
    let count = outputs.len() / s.out_image_len();
    let (p, columns) = (s.positions(), count * s.positions());
    for (i, image) in outputs.chunks_exact_mut(s.out_image_len()).enumerate() {
        for (o, dst) in image.chunks_exact_mut(p).enumerate() {
            dst.copy_from_slice(&channels[o * columns + i * p..][..p]);
        }
    }
}
