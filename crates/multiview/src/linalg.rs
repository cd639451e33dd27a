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

/// Unit right null vector of a 4×4 matrix (the right singular vector of its smallest singular
/// value).
pub(crate) fn null_vector_4(a: &Matrix4<f64>) -> Option<Vector4<f64>> {
    if !a.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = a.try_svd_unordered(false, true, DECOMPOSITION_EPS, DECOMPOSITION_MAX_ITERATIONS)?;
    let v_t = svd.v_t?;
    let smallest = svd.singular_values.imin();
    Some(v_t.row(smallest).transpose())
}

/// Eigenvector of the smallest eigenvalue of a symmetric 9×9 matrix (`AᵀA` of a DLT system).
pub(crate) fn smallest_eigenvector_9(m: &Matrix9) -> Option<Vector9> {
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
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
