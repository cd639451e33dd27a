//! Small fixed-size decompositions with the guards the solvers need: inputs are checked for
//! finiteness first (nalgebra's sorted SVD panics on NaN), iteration counts are bounded, and
//! orderings are done here rather than trusted.

use nalgebra::{Matrix3, Matrix4, SMatrix, SVector, SymmetricEigen, Vector3, Vector4};

/// Convergence tolerance and iteration cap for nalgebra's iterative decompositions. 1e-15 is a
/// few ulps; the cap is far above the ~10·n sweeps these small matrices need.
const DECOMPOSITION_EPS: f64 = 1e-15;
const DECOMPOSITION_MAX_ITERATIONS: usize = 500;

pub(crate) type Matrix9 = SMatrix<f64, 9, 9>;
pub(crate) type Vector9 = SVector<f64, 9>;

/// Sweeps of the one-sided Jacobi SVD in [`null_vector_4`]; it converges quadratically and
/// 4×4 DLT matrices need 4–6, so the cap only bounds garbage.
const JACOBI_MAX_SWEEPS: usize = 30;

/// Unit right null vector of a 4×4 matrix (the right singular vector of its smallest singular
/// value), by one-sided (Hestenes) Jacobi: column pairs of `A` are rotated until orthogonal,
/// the rotations accumulate `V`, and the column norms are the singular values. Hand-written
/// because nalgebra's general SVD was 21 % of a monocular initialisation run on ICL-NUIM
/// (a 4×4 SVD per triangulated match and motion hypothesis, perf); one triangulation went
/// from 814 to 651 ns (`cargo bench -p multiview --bench solvers -- triangulate`) with the
/// same accuracy (Jacobi has high relative accuracy; checked against nalgebra's SVD in the
/// tests).
pub(crate) fn null_vector_4(a: &Matrix4<f64>) -> Option<Vector4<f64>> {
    if !a.iter().all(|x| x.is_finite()) {
        return None;
    }
    // Columns of A (rotated in place) and of V.
    let mut u: [[f64; 4]; 4] = std::array::from_fn(|j| std::array::from_fn(|i| a[(i, j)]));
    let mut v = [[0.0f64; 4]; 4];
    for (j, col) in v.iter_mut().enumerate() {
        col[j] = 1.0;
    }
    let dot = |x: &[f64; 4], y: &[f64; 4]| x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3];
    for _ in 0..JACOBI_MAX_SWEEPS {
        let mut rotated = false;
        for p in 0..3 {
            for q in p + 1..4 {
                let alpha = dot(&u[p], &u[p]);
                let beta = dot(&u[q], &u[q]);
                let gamma = dot(&u[p], &u[q]);
                if !(gamma.abs() > f64::EPSILON * (alpha * beta).sqrt()) {
                    continue;
                }
                rotated = true;
                let zeta = (beta - alpha) / (2.0 * gamma);
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                let s = c * t;
                for m in [&mut u, &mut v] {
                    let (cp, cq) = (m[p], m[q]);
                    for k in 0..4 {
                        m[p][k] = c * cp[k] - s * cq[k];
                        m[q][k] = s * cp[k] + c * cq[k];
                    }
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let norms = u.map(|col| dot(&col, &col));
    let smallest = (0..4).min_by(|&i, &j| norms[i].total_cmp(&norms[j]))?;
    let x = Vector4::from(v[smallest]);
    let len = x.norm();
    (len > 0.0 && len.is_finite()).then(|| x / len)
}

/// Most inverse-iteration steps of [`smallest_eigenvector_9`]; each gains a factor
/// (λ₁ + δ)/(λ₂ + δ), and RANSAC samples that are not degenerate converge in 2–10.
const INVERSE_ITERATION_MAX_STEPS: usize = 60;
/// Relative shift δ/trace(M) that keeps the Cholesky factor of a singular `AᵀA` (an exact
/// 8-point system) finite; inverse iteration corrects the direction error it causes.
const INVERSE_ITERATION_SHIFT: f64 = 1e-12;
/// Stop when successive unit iterates differ by less than this.
const INVERSE_ITERATION_TOLERANCE: f64 = 1e-14;

/// Eigenvector of the smallest eigenvalue of a symmetric positive semi-definite 9×9 matrix
/// (`AᵀA` of a DLT system), by inverse iteration on a Cholesky factor of `M + δI`: a RANSAC
/// iteration needs only this one eigenvector, and nalgebra's full symmetric eigendecomposition
/// was 47 % of `initialize` (criterion bench `initialize/sequential`, perf). Falls back to the
/// full decomposition when the factorisation fails (not positive semi-definite: not an `AᵀA`).
pub(crate) fn smallest_eigenvector_9(m: &Matrix9) -> Option<Vector9> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let trace = m.trace();
    if !(trace > 0.0) {
        return full_smallest_eigenvector_9(m);
    }
    let shifted = m + Matrix9::identity() * (INVERSE_ITERATION_SHIFT * trace);
    let Some(cholesky) = shifted.cholesky() else {
        return full_smallest_eigenvector_9(m);
    };
    // A start with no special direction (any fixed vector not orthogonal to the answer).
    let mut x = Vector9::from_fn(|i, _| 1.0 + 0.1 * i as f64).normalize();
    for _ in 0..INVERSE_ITERATION_MAX_STEPS {
        let mut y = cholesky.solve(&x);
        let norm = y.norm();
        if !(norm > 0.0 && norm.is_finite()) {
            return full_smallest_eigenvector_9(m);
        }
        y /= norm;
        // The sign of an eigenvector is free: compare up to it.
        if y.dot(&x) < 0.0 {
            y = -y;
        }
        let change = (y - x).norm();
        x = y;
        if change < INVERSE_ITERATION_TOLERANCE {
            break;
        }
    }
    Some(x)
}

/// [`smallest_eigenvector_9`] by the full symmetric eigendecomposition.
fn full_smallest_eigenvector_9(m: &Matrix9) -> Option<Vector9> {
    let eigen = SymmetricEigen::try_new(*m, DECOMPOSITION_EPS, DECOMPOSITION_MAX_ITERATIONS)?;
    let smallest = eigen.eigenvalues.imin();
    Some(eigen.eigenvectors.column(smallest).into_owned())
}

/// Eigen-decomposition of a symmetric 4×4 matrix: the eigenvector of the largest eigenvalue.
pub(crate) fn largest_eigenvector_4(m: &Matrix4<f64>) -> Option<Vector4<f64>> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let eigen = SymmetricEigen::try_new(*m, DECOMPOSITION_EPS, DECOMPOSITION_MAX_ITERATIONS)?;
    let largest = eigen.eigenvalues.imax();
    Some(eigen.eigenvectors.column(largest).into_owned())
}

/// Eigenvalues (ascending) and matching eigenvectors (columns) of a symmetric 3×3 matrix.
pub(crate) fn symmetric_eigen_3(m: &Matrix3<f64>) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let eigen = SymmetricEigen::try_new(*m, DECOMPOSITION_EPS, DECOMPOSITION_MAX_ITERATIONS)?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| eigen.eigenvalues[i].total_cmp(&eigen.eigenvalues[j]));
    let values = Vector3::new(
        eigen.eigenvalues[order[0]],
        eigen.eigenvalues[order[1]],
        eigen.eigenvalues[order[2]],
    );
    let vectors = Matrix3::from_columns(&[
        eigen.eigenvectors.column(order[0]).into_owned(),
        eigen.eigenvectors.column(order[1]).into_owned(),
        eigen.eigenvectors.column(order[2]).into_owned(),
    ]);
    Some((values, vectors))
}

/// SVD `m = U diag(s) Vᵀ` of a 3×3 matrix with `s` in descending order; returns `(U, s, V)`.
pub(crate) fn svd3_sorted(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = m.try_svd_unordered(true, true, DECOMPOSITION_EPS, DECOMPOSITION_MAX_ITERATIONS)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| s[j].total_cmp(&s[i]));
    let u_sorted = Matrix3::from_columns(&[
        u.column(order[0]).into_owned(),
        u.column(order[1]).into_owned(),
        u.column(order[2]).into_owned(),
    ]);
    let v_sorted = Matrix3::from_columns(&[
        v_t.row(order[0]).transpose(),
        v_t.row(order[1]).transpose(),
        v_t.row(order[2]).transpose(),
    ]);
    Some((
        u_sorted,
        Vector3::new(s[order[0]], s[order[1]], s[order[2]]),
        v_sorted,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sorted_svd_reconstructs() {
        let m = Matrix3::new(2.0, -1.0, 0.5, 0.3, 4.0, 1.0, -2.0, 0.1, 0.7);
        let (u, s, v) = svd3_sorted(&m).unwrap();
        assert!(s[0] >= s[1] && s[1] >= s[2]);
        let back = u * Matrix3::from_diagonal(&s) * v.transpose();
        assert!((back - m).norm() < 1e-12);
    }

    #[test]
    fn nan_input_is_refused_not_panicking() {
        let mut m = Matrix3::identity();
        m[(1, 1)] = f64::NAN;
        assert!(svd3_sorted(&m).is_none());
        assert!(null_vector_4(&Matrix4::from_element(f64::INFINITY)).is_none());
    }

    /// Deterministic uniform numbers in [-1, 1) (a 64-bit LCG).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// nalgebra's SVD, the reference for the Jacobi null vector.
    fn reference_null_vector(a: &Matrix4<f64>) -> Vector4<f64> {
        let svd = a.svd(false, true);
        let v_t = svd.v_t.unwrap();
        v_t.row(svd.singular_values.imin()).transpose()
    }

    #[test]
    fn jacobi_null_vector_matches_nalgebra_svd() {
        let mut next = uniform(7);
        for trial in 0..2000 {
            let mut a = Matrix4::from_fn(|_, _| next());
            if trial % 2 == 1 {
                // Nearly rank 3, like the DLT matrix of a well-triangulated point.
                let svd = a.svd(true, true);
                let mut s = svd.singular_values;
                let i = s.imin();
                s[i] *= 1e-9;
                a = svd.u.unwrap() * Matrix4::from_diagonal(&s) * svd.v_t.unwrap();
            }
            let ours = null_vector_4(&a).unwrap();
            let reference = reference_null_vector(&a);
            // Same vector up to sign, wherever the smallest singular value is separated.
            let s = a.singular_values();
            let mut sorted = [s[0], s[1], s[2], s[3]];
            sorted.sort_by(f64::total_cmp);
            if sorted[1] > 1.01 * sorted[0] {
                let tolerance = if trial % 2 == 1 { 1e-12 } else { 1e-9 };
                assert!(
                    (ours.dot(&reference).abs() - 1.0).abs() < tolerance,
                    "trial {trial}: {ours} vs {reference}"
                );
            }
        }
    }

    #[test]
    fn inverse_iteration_matches_the_full_eigendecomposition() {
        let mut next = uniform(11);
        for trial in 0..500 {
            // AᵀA of 8 rows (rank 8: an exact null vector) or 16 rows (noisy least squares).
            let rows = if trial % 2 == 0 { 8 } else { 16 };
            let mut ata = Matrix9::zeros();
            for _ in 0..rows {
                let r = Vector9::from_fn(|_, _| next());
                ata.ger(1.0, &r, &r, 1.0);
            }
            let ours = smallest_eigenvector_9(&ata).unwrap();
            let eigen = SymmetricEigen::new(ata);
            let mut values: Vec<f64> = eigen.eigenvalues.iter().copied().collect();
            values.sort_by(f64::total_cmp);
            let reference = eigen
                .eigenvectors
                .column(eigen.eigenvalues.imin())
                .into_owned();
            if values[1] > 1.5 * values[0] {
                assert!(
                    (ours.dot(&reference).abs() - 1.0).abs() < 1e-10,
                    "trial {trial}: eigenvalues {values:?}"
                );
            }
        }
    }

    #[test]
    fn null_vector_of_rank_deficient_matrix() {
        let x = Vector4::new(1.0, 2.0, -1.0, 0.5).normalize();
        // Rows orthogonal to x.
        let rows = [
            Vector4::new(2.0, -1.0, 0.0, 0.0),
            Vector4::new(1.0, 0.0, 1.0, 0.0),
            Vector4::new(0.0, 0.0, 1.0, 2.0),
        ];
        let mut a = Matrix4::zeros();
        for (i, r) in rows.iter().enumerate() {
            a.set_row(i, &r.transpose());
        }
        let n = null_vector_4(&a).unwrap();
        assert!((n.dot(&x).abs() - 1.0).abs() < 1e-12);
    }
}
