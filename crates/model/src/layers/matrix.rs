//! The two pieces under this crate's own kernels (the convolution's passes in `im2col`, the
//! recurrence in `recurrence`): scratch buffers a thread reuses, and one GEMM call on strided
//! matrix views (a transposed operand is a view, never a copy).

thread_local! {
    /// Buffers a thread has used and may reuse: a training step runs the same shapes again and
    /// again, and a fresh multi-megabyte buffer costs page faults and zeroing every time.
    static SPARE_BUFFERS: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A buffer of `len` values from the thread's spares, returned to them on drop. Its contents
/// are unspecified (whatever a previous use left, zeros where it grew): users overwrite it.
pub(crate) struct Scratch(Vec<f32>);

impl Scratch {
    pub(crate) fn new(len: usize) -> Self {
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

/// A row-major matrix view inside a slice, with an explicit row stride (a transposed view
/// swaps the strides).
#[derive(Clone, Copy)]
pub(crate) struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    pub(crate) fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    pub(crate) fn transposed(self) -> Self {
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

/// Products of at least this many multiply-adds use every thread (flex's own threshold):
/// below it, waking the pool costs more than the second core saves.
const PARALLEL_PRODUCT: usize = 192 * 192 * 192;

/// How to split an `m` × `k` by `k` × `n` product that nothing else runs beside.
pub(crate) fn parallelism(m: usize, k: usize, n: usize) -> gemm::Parallelism {
    if m * k * n >= PARALLEL_PRODUCT {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    }
}

/// dst (rows × cols, row-major, contiguous) = lhs · rhs, or += when `accumulate`.
pub(crate) fn matmul_into(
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
