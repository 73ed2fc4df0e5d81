//! One safe door to the `gemm` crate for the texture nets: strided read-only matrices whose
//! bounds are checked once, so the convolution, the nearest-feature search and the Gram
//! matrix share one `unsafe` call instead of each carrying its own.

/// A read-only matrix view: element (i, j) is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy)]
pub struct Strided<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a> Strided<'a> {
    /// `data` as a `rows` x `cols` row-major matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Strided { data, rows, cols, row_stride: cols, col_stride: 1 }
    }

    /// The transpose, read through swapped strides (no copy).
    pub fn t(self) -> Self {
        Strided { rows: self.cols, cols: self.rows, row_stride: self.col_stride, col_stride: self.row_stride, ..self }
    }

    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride < self.data.len()
    }
}

/// `out` (a.rows x b.cols, row-major) = `scale` * a * b, overwriting `out`; single-threaded,
/// so callers parallelise over blocks and results do not depend on the thread count.
pub fn matmul(out: &mut [f32], a: Strided, b: Strided, scale: f32) {
    assert_eq!(a.cols, b.rows, "matmul: {}x{} times {}x{}", a.rows, a.cols, b.rows, b.cols);
    assert_eq!(out.len(), a.rows * b.cols, "matmul: output is not {}x{}", a.rows, b.cols);
    assert!(a.in_bounds() && b.in_bounds(), "matmul: a view reaches past its data");
    // SAFETY: out is a.rows x b.cols row-major (length checked); every element either view
    // reads lies inside its slice (checked above); out does not alias the inputs (&mut).
    unsafe {
        gemm::gemm(
            a.rows,
            b.cols,
            a.cols,
            out.as_mut_ptr(),
            1,
            b.cols as isize,
            false,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            0.0,
            scale,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_direct_product_through_transposed_views() {
        // a: 2x3, b stored as its 4x3 transpose.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let bt: Vec<f32> = (0..12).map(|v| v as f32 * 0.5 - 2.0).collect();
        let mut out = vec![9.0; 8];
        matmul(&mut out, Strided::row_major(&a, 2, 3), Strided::row_major(&bt, 4, 3).t(), 2.0);
        for i in 0..2 {
            for j in 0..4 {
                let want: f32 = (0..3).map(|k| a[i * 3 + k] * bt[j * 3 + k]).sum::<f32>() * 2.0;
                assert!((out[i * 4 + j] - want).abs() < 1e-5, "({i},{j}) {} vs {want}", out[i * 4 + j]);
            }
        }
    }

    #[test]
    #[should_panic(expected = "reaches past")]
    fn a_view_past_its_data_is_refused() {
        let a = [1.0; 5];
        let mut out = vec![0.0; 4];
        matmul(&mut out, Strided::row_major(&a, 2, 3), Strided::row_major(&a, 3, 2), 1.0);
    }
}
