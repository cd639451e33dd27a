//! The orthonormal 8x8 DCT-II (the paper's Equation (1)) and its inverse (Equation (2)), as two
//! passes of an 8x8 basis matrix: `F = C B Cᵀ`, `B = Cᵀ F C`.

use std::sync::OnceLock;

/// Block side.
pub const N: usize = 8;

/// `C[u][x] = c(u) cos((2x + 1) u π / 16)`, `c(0) = √(1/8)`, `c(u > 0) = √(2/8)`.
fn basis() -> &'static [[f32; N]; N] {
    static BASIS: OnceLock<[[f32; N]; N]> = OnceLock::new();
    BASIS.get_or_init(|| {
        let mut c = [[0.0f32; N]; N];
        for (u, row) in c.iter_mut().enumerate() {
            let scale = if u == 0 {
                (1.0 / N as f64).sqrt()
            } else {
                (2.0 / N as f64).sqrt()
            };
            for (x, value) in row.iter_mut().enumerate() {
                let angle = (2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / (2 * N) as f64;
                *value = (scale * angle.cos()) as f32;
            }
        }
        c
    })
}

/// Forward transform of one block (rows are y, columns x), in place.
pub fn forward(block: &mut [[f32; N]; N]) {
    let c = basis();
    // tmp = C B  (transform the columns), then F = tmp Cᵀ (the rows).
    let mut tmp = [[0.0f32; N]; N];
    for u in 0..N {
        for x in 0..N {
            let mut sum = 0.0;
            for y in 0..N {
                sum += c[u][y] * block[y][x];
            }
            tmp[u][x] = sum;
        }
    }
    for u in 0..N {
        for v in 0..N {
            let mut sum = 0.0;
            for x in 0..N {
                sum += tmp[u][x] * c[v][x];
            }
            block[u][v] = sum;
        }
    }
}

/// Inverse transform of one block, in place.
pub fn inverse(block: &mut [[f32; N]; N]) {
    let c = basis();
    let mut tmp = [[0.0f32; N]; N];
    for y in 0..N {
        for v in 0..N {
            let mut sum = 0.0;
            for u in 0..N {
                sum += c[u][y] * block[u][v];
            }
            tmp[y][v] = sum;
        }
    }
    for y in 0..N {
        for x in 0..N {
            let mut sum = 0.0;
            for v in 0..N {
                sum += tmp[y][v] * c[v][x];
            }
            block[y][x] = sum;
        }
    }
}

/// The JPEG zig-zag order: `ZIGZAG[k]` is the (row, column) of the k-th coefficient.
pub const ZIGZAG: [(u8, u8); 64] = {
    let mut order = [(0u8, 0u8); 64];
    let mut k = 0;
    let mut s = 0;
    while s < 2 * N - 1 {
        // Even diagonals run up-right (row falling), odd ones down-left.
        let mut i = 0;
        while i < N {
            if i <= s {
                let row = if s % 2 == 0 { s - i } else { i };
                let col = s - row;
                if row < N && col < N {
                    order[k] = (row as u8, col as u8);
                    k += 1;
                }
            }
            i += 1;
        }
        s += 1;
    }
    order
};

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct double sum of Equation (1), as the reference for the separable form.
    fn reference_forward(block: &[[f32; N]; N]) -> [[f64; N]; N] {
        let mut out = [[0.0f64; N]; N];
        let c = |u: usize| {
            if u == 0 {
                (1.0f64 / 8.0).sqrt()
            } else {
                (2.0f64 / 8.0).sqrt()
            }
        };
        for (u, row) in out.iter_mut().enumerate() {
            for (v, value) in row.iter_mut().enumerate() {
                let mut sum = 0.0;
                for (y, line) in block.iter().enumerate() {
                    for (x, &pixel) in line.iter().enumerate() {
                        sum += f64::from(pixel)
                            * ((2 * y + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos()
                            * ((2 * x + 1) as f64 * v as f64 * std::f64::consts::PI / 16.0).cos();
                    }
                }
                *value = c(u) * c(v) * sum;
            }
        }
        out
    }

    fn test_block() -> [[f32; N]; N] {
        let mut block = [[0.0f32; N]; N];
        for (y, row) in block.iter_mut().enumerate() {
            for (x, value) in row.iter_mut().enumerate() {
                *value = ((y * 37 + x * 91 + y * x * 13) % 255) as f32 - 128.0;
            }
        }
        block
    }

    #[test]
    fn separable_forward_matches_the_double_sum() {
        let block = test_block();
        let expected = reference_forward(&block);
        let mut got = block;
        forward(&mut got);
        for u in 0..N {
            for v in 0..N {
                assert!(
                    (f64::from(got[u][v]) - expected[u][v]).abs() < 1e-3,
                    "({u},{v}): {} vs {}",
                    got[u][v],
                    expected[u][v]
                );
            }
        }
    }

    #[test]
    fn inverse_undoes_forward() {
        let block = test_block();
        let mut round = block;
        forward(&mut round);
        inverse(&mut round);
        for y in 0..N {
            for x in 0..N {
                assert!((round[y][x] - block[y][x]).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn zigzag_is_a_permutation_starting_like_jpeg() {
        let mut seen = [false; 64];
        for &(r, c) in &ZIGZAG {
            seen[r as usize * 8 + c as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
        assert_eq!(
            &ZIGZAG[..6],
            &[(0, 0), (0, 1), (1, 0), (2, 0), (1, 1), (0, 2)]
        );
        assert_eq!(ZIGZAG[63], (7, 7));
    }
}
