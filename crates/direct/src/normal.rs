//! The Gauss–Newton normal equations `A = Σ wᵢ Jᵢ Jᵢᵀ`, `b = Σ wᵢ Jᵢ rᵢ`, accumulated in one
//! streaming pass: only the 21 unique entries of the symmetric 6×6 `A` (upper triangle, row
//! by row) and the 6 entries of `b`, as the paper's "Linear System Generation" block does.

use nalgebra::{Matrix6, Vector6};

/// One residual's row of the system: its Jacobian, residual and robust weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualRow {
    pub jacobian: [f64; 6],
    pub residual: f64,
    pub weight: f64,
}

/// Streaming accumulator of the normal equations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEquations {
    /// Upper triangle of `A`, row-major: (0,0), (0,1), …, (0,5), (1,1), …, (5,5).
    pub upper: [f64; 21],
    pub b: [f64; 6],
    /// `Σ w r²` and the number of rows, for the error the solver compares.
    pub weighted_squared_error: f64,
    pub count: usize,
}

impl Default for NormalEquations {
    fn default() -> Self {
        Self {
            upper: [0.0; 21],
            b: [0.0; 6],
            weighted_squared_error: 0.0,
            count: 0,
        }
    }
}

impl NormalEquations {
    /// Adds one row: 21 + 6 multiply-adds.
    ///
    /// Scalar on purpose: SIMD here does not pay. `cargo bench --workspace --bench accumulate`
    /// (2026-12-25, thread CPU, 5 244 rows at 320×240): the accumulation is 3.5 µs of a
    /// 203.7 µs `linearise` pass (1.7 %; projection, bilinear lookup and Jacobian are the
    /// rest), and a variant laid out for the vector units (full 6×6, 6-wide rows) ran 0.99×
    /// its time (the 27 sums are independent chains, presumably bound by add latency rather
    /// than by arithmetic width).
    #[inline(always)]
    pub fn add(&mut self, jacobian: &[f64; 6], residual: f64, weight: f64) {
        let mut k = 0;
        for i in 0..6 {
            let wj = weight * jacobian[i];
            for &jj in &jacobian[i..] {
                self.upper[k] += wj * jj;
                k += 1;
            }
            self.b[i] += wj * residual;
        }
        self.weighted_squared_error += weight * residual * residual;
        self.count += 1;
    }

    pub fn add_row(&mut self, row: &ResidualRow) {
        self.add(&row.jacobian, row.residual, row.weight);
    }

    /// The full symmetric `A`.
    pub fn matrix(&self) -> Matrix6<f64> {
        let mut a = Matrix6::zeros();
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                a[(i, j)] = self.upper[k];
                a[(j, i)] = self.upper[k];
                k += 1;
            }
        }
        a
    }

    pub fn vector(&self) -> Vector6<f64> {
        Vector6::from_column_slice(&self.b)
    }

    /// The Levenberg–Marquardt step `δ = −(A + λ·diag(A))⁻¹ b`, or `None` when singular.
    pub fn solve(&self, lambda: f64) -> Option<Vector6<f64>> {
        let mut a = self.matrix();
        for i in 0..6 {
            a[(i, i)] *= 1.0 + lambda;
        }
        a.cholesky().map(|c| -c.solve(&self.vector()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn streamed_rows_equal_the_dense_products() {
        // Rows spanning magnitudes, as image gradients times depths do.
        let rows: Vec<ResidualRow> = (0..500)
            .map(|i| {
                let f = i as f64;
                ResidualRow {
                    jacobian: [
                        (f * 0.37).sin() * 40.0,
                        (f * 0.11).cos() * 3.0,
                        (f * 1.3).sin() * 0.2,
                        f.sqrt(),
                        -(f * 0.7).cos() * 90.0,
                        (f * 0.05).sin(),
                    ],
                    residual: (f * 0.9).sin() * 20.0,
                    weight: if i % 3 == 0 { 0.4 } else { 1.0 },
                }
            })
            .collect();
        let mut streamed = NormalEquations::default();
        rows.iter().for_each(|r| streamed.add_row(r));
        let n = rows.len();
        let j = DMatrix::from_fn(n, 6, |i, c| rows[i].jacobian[c]);
        let w = DMatrix::from_diagonal(&DVector::from_fn(n, |i, _| rows[i].weight));
        let r = DVector::from_fn(n, |i, _| rows[i].residual);
        let a = j.transpose() * &w * &j;
        let b = j.transpose() * &w * r;
        let a_err = (streamed.matrix() - a.fixed_view::<6, 6>(0, 0)).norm() / a.norm();
        let b_err = (streamed.vector() - b.fixed_rows::<6>(0)).norm() / b.norm();
        assert!(a_err < 1e-12 && b_err < 1e-12, "{a_err} {b_err}");
    }
}
