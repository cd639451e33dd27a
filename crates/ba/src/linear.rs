//! The reduced camera system `S δc = b`: block storage, and its Cholesky solution with faer
//! (dense, or sparse with the symbolic analysis done once per solve).

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::{
    LltParams, LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::linalg::cholesky::llt::solve::{solve_in_place_scratch, solve_in_place_with_conj};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, Mat, Par, Side, Spec};
use nalgebra::SMatrix;

/// How the reduced camera system is factorised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinearSolver {
    /// Dense below [`DENSE_MAX_DIMENSION`] unknowns, sparse above.
    #[default]
    Auto,
    /// Dense Cholesky (faer) of the whole Schur complement.
    Dense,
    /// Sparse supernodal/simplicial Cholesky (faer) with an AMD ordering.
    Sparse,
}

/// Largest reduced-system dimension (variable cameras × tangent size) factorised densely by
/// [`LinearSolver::Auto`]. Measured with the `schur_solvers` bench (banded co-visibility, tracks
/// of up to 8 consecutive keyframes, one thread): per step dense/sparse time was 0.31 at 102
/// unknowns, 1.04 at 282, 1.0–1.3 up to 582, 3.3 at 762, 4.9 at 1182 and 24 at 2382. Dense wins
/// below ~50 SE(3) cameras (no permutation or scatter overhead), sparse above.
pub const DENSE_MAX_DIMENSION: usize = 300;

/// Upper-triangular block structure of the reduced camera system: block `k` couples variable
/// cameras `pairs[k] = (a, b)` with `a ≤ b`; the first `cameras` blocks are the diagonal ones.
#[derive(Debug, Clone)]
pub(crate) struct BlockStructure {
    pub cameras: usize,
    pub pairs: Vec<(u32, u32)>,
}

pub(crate) enum Factoriser {
    Dense {
        matrix: Mat<f64>,
        rhs: Mat<f64>,
        memory: MemBuffer,
        par: Par,
    },
    Sparse {
        col_ptr: Vec<usize>,
        row_idx: Vec<usize>,
        /// For each stored entry, `(block, element)` it is read from (column-major in the block).
        source: Vec<(u32, u32)>,
        values: Vec<f64>,
        symbolic: Box<SymbolicCholesky<usize>>,
        factor: Vec<f64>,
        rhs: Mat<f64>,
        memory: MemBuffer,
        par: Par,
    },
}

impl std::fmt::Debug for Factoriser {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Factoriser::Dense { matrix, .. } => write!(f, "Dense({})", matrix.nrows()),
            Factoriser::Sparse { col_ptr, .. } => write!(f, "Sparse({})", col_ptr.len() - 1),
        }
    }
}

impl Factoriser {
    /// Sets up the factorisation for a structure; `None` if faer's symbolic analysis fails
    /// (it only fails on allocation overflow).
    pub fn new<const D: usize>(
        structure: &BlockStructure,
        choice: LinearSolver,
        par: Par,
    ) -> Option<Self> {
        let n = structure.cameras * D;
        let dense = match choice {
            LinearSolver::Dense => true,
            LinearSolver::Sparse => false,
            LinearSolver::Auto => n <= DENSE_MAX_DIMENSION,
        };
        if dense {
            let memory = MemBuffer::new(StackReq::any_of(&[
                cholesky_in_place_scratch::<f64>(n, par, Spec::<LltParams, f64>::default()),
                solve_in_place_scratch::<f64>(n, 1, par),
            ]));
            return Some(Factoriser::Dense {
                matrix: Mat::zeros(n, n),
                rhs: Mat::zeros(n, 1),
                memory,
                par,
            });
        }
        // Lower-triangular CSC: column (a, j) holds the rows of diagonal block a with i ≥ j, then
        // the rows of every block (a, b), b > a, in increasing b.
        let mut below: Vec<Vec<(u32, u32)>> = vec![Vec::new(); structure.cameras];
        for (k, &(a, b)) in structure.pairs.iter().enumerate() {
            if a != b {
                below[a as usize].push((b, k as u32));
            }
        }
        for list in &mut below {
            list.sort_unstable();
        }
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut source = Vec::new();
        col_ptr.push(0);
        for (a, below_a) in below.iter().enumerate() {
            for j in 0..D {
                for i in j..D {
                    row_idx.push(a * D + i);
                    source.push((a as u32, (i + j * D) as u32));
                }
                for &(b, k) in below_a {
                    for i in 0..D {
                        row_idx.push(b as usize * D + i);
                        // S_ba(i, j) = S_ab(j, i), stored column-major.
                        source.push((k, (j + i * D) as u32));
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        let symbolic = factorize_symbolic_cholesky(
            SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .ok()?;
        let memory = MemBuffer::new(StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Spec::<LltParams, f64>::default()),
            symbolic.solve_in_place_scratch::<f64>(1, par),
        ]));
        let factor = vec![0.0; symbolic.len_val()];
        let values = vec![0.0; row_idx.len()];
        Some(Factoriser::Sparse {
            col_ptr,
            row_idx,
            source,
            values,
            symbolic: Box::new(symbolic),
            factor,
            rhs: Mat::zeros(n, 1),
            memory,
            par,
        })
    }

    pub fn is_dense(&self) -> bool {
        matches!(self, Factoriser::Dense { .. })
    }

    /// Solves `S x = b` for the symmetric block matrix `blocks` (upper blocks of `structure`),
    /// overwriting `b` with `x`. Returns false when `S` is not numerically positive definite.
    pub fn solve<const D: usize>(
        &mut self,
        structure: &BlockStructure,
        blocks: &[SMatrix<f64, D, D>],
        b: &mut [f64],
    ) -> bool {
        match self {
            Factoriser::Dense {
                matrix,
                rhs,
                memory,
                par,
            } => {
                matrix.fill(0.0);
                for (block, &(a, bb)) in blocks.iter().zip(&structure.pairs) {
                    let (row0, col0) = (bb as usize * D, a as usize * D);
                    for j in 0..D {
                        for i in 0..D {
                            matrix[(row0 + i, col0 + j)] = block[(j, i)];
                        }
                    }
                }
                let stack = MemStack::new(memory);
                if cholesky_in_place(
                    matrix.as_mut(),
                    LltRegularization::default(),
                    *par,
                    stack,
                    Spec::<LltParams, f64>::default(),
                )
                .is_err()
                {
                    return false;
                }
                for (k, value) in b.iter().enumerate() {
                    rhs[(k, 0)] = *value;
                }
                solve_in_place_with_conj(matrix.as_ref(), Conj::No, rhs.as_mut(), *par, stack);
                for (k, value) in b.iter_mut().enumerate() {
                    *value = rhs[(k, 0)];
                }
                true
            }
            Factoriser::Sparse {
                col_ptr,
                row_idx,
                source,
                values,
                symbolic,
                factor,
                rhs,
                memory,
                par,
            } => {
                for (value, &(block, element)) in values.iter_mut().zip(source.iter()) {
                    *value = blocks[block as usize].as_slice()[element as usize];
                }
                let n = col_ptr.len() - 1;
                let matrix = SparseColMatRef::new(
                    SymbolicSparseColMatRef::new_checked(n, n, col_ptr, None, row_idx),
                    values,
                );
                let stack = MemStack::new(memory);
                let Ok(llt) = symbolic.factorize_numeric_llt(
                    factor,
                    matrix,
                    Side::Lower,
                    LltRegularization::default(),
                    *par,
                    stack,
                    Spec::<LltParams, f64>::default(),
                ) else {
                    return false;
                };
                for (k, value) in b.iter().enumerate() {
                    rhs[(k, 0)] = *value;
                }
                llt.solve_in_place_with_conj(Conj::No, rhs.as_mut(), *par, stack);
                for (k, value) in b.iter_mut().enumerate() {
                    *value = rhs[(k, 0)];
                }
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random SPD block matrix solved densely and sparsely agrees with nalgebra's solution.
    #[test]
    fn dense_and_sparse_solutions_agree() {
        const D: usize = 3;
        let structure = BlockStructure {
            cameras: 4,
            pairs: vec![(0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (1, 3), (0, 3)],
        };
        let n = structure.cameras * D;
        // Build a full SPD matrix A = M Mᵀ + n I restricted to the block pattern, then store it
        // as blocks.
        let mut full = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut seed = 1u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut blocks = Vec::new();
        for &(a, b) in &structure.pairs {
            let mut block = SMatrix::<f64, D, D>::from_fn(|_, _| next());
            if a == b {
                block = block * block.transpose() + SMatrix::<f64, D, D>::identity() * 8.0;
            }
            for i in 0..D {
                for j in 0..D {
                    full[(a as usize * D + i, b as usize * D + j)] = block[(i, j)];
                    full[(b as usize * D + j, a as usize * D + i)] = block[(i, j)];
                }
            }
            blocks.push(block);
        }
        let rhs: Vec<f64> = (0..n).map(|k| k as f64 - 3.0).collect();
        let expected = full
            .clone()
            .cholesky()
            .expect("test matrix is SPD")
            .solve(&nalgebra::DVector::from_vec(rhs.clone()));
        for choice in [LinearSolver::Dense, LinearSolver::Sparse] {
            let mut factoriser = Factoriser::new::<D>(&structure, choice, Par::Seq).unwrap();
            assert_eq!(factoriser.is_dense(), choice == LinearSolver::Dense);
            let mut x = rhs.clone();
            assert!(factoriser.solve::<D>(&structure, &blocks, &mut x));
            for k in 0..n {
                assert!((x[k] - expected[k]).abs() < 1e-10, "{choice:?} {k}");
            }
        }
    }
}
