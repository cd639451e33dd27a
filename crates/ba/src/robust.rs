//! Robust kernels on the squared error `s = chi²`, applied as Ceres and g2o do.

/// chi² of 2 degrees of freedom at 95 %: ORB-SLAM's monocular outlier threshold.
pub const CHI2_2DOF_95: f64 = 5.991;

/// ORB-SLAM's Huber width for monocular pixel residuals: `sqrt(5.991)`.
pub const HUBER_DELTA_MONOCULAR: f64 = 2.447_651_936_039_926_5;

/// Robust loss `ρ(s)` of the squared (information-weighted) error `s`; the cost is `½ Σ ρ(s)`.
///
/// The solver uses iteratively reweighted least squares: each observation's residual and
/// Jacobian are scaled by `sqrt(ρ'(s))`. For Huber `ρ'' ≤ 0`, where Ceres's corrector also drops
/// its second-order term, so this is exactly what Ceres and g2o compute.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum RobustKernel {
    /// Plain least squares, `ρ(s) = s`.
    #[default]
    None,
    /// Huber with width `delta` (in units of the whitened residual):
    /// `ρ(s) = s` for `s ≤ δ²`, else `2δ√s − δ²`.
    Huber { delta: f64 },
}

impl RobustKernel {
    /// `ρ(s)`.
    #[inline]
    pub fn rho(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => s,
            RobustKernel::Huber { delta } => {
                if s <= delta * delta {
                    s
                } else {
                    2.0 * delta * s.sqrt() - delta * delta
                }
            }
        }
    }

    /// `ρ'(s)`, the IRLS weight.
    #[inline]
    pub fn weight(&self, s: f64) -> f64 {
        match *self {
            RobustKernel::None => 1.0,
            RobustKernel::Huber { delta } => {
                if s <= delta * delta {
                    1.0
                } else {
                    delta / s.sqrt()
                }
            }
        }
    }

    pub(crate) fn is_valid(&self) -> bool {
        match *self {
            RobustKernel::None => true,
            RobustKernel::Huber { delta } => delta.is_finite() && delta > 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_weight_is_the_derivative_of_rho() {
        let kernel = RobustKernel::Huber { delta: 1.5 };
        for s in [0.1, 1.0, 2.24, 2.26, 10.0, 400.0] {
            let h = 1e-6 * s;
            let numeric = (kernel.rho(s + h) - kernel.rho(s - h)) / (2.0 * h);
            assert!((numeric - kernel.weight(s)).abs() < 1e-6, "s={s}");
        }
        assert_eq!(kernel.rho(1.0), 1.0);
        assert!((kernel.rho(9.0) - (2.0 * 1.5 * 3.0 - 2.25)).abs() < 1e-12);
    }

    #[test]
    fn monocular_delta_is_sqrt_of_chi2_threshold() {
        assert!((HUBER_DELTA_MONOCULAR * HUBER_DELTA_MONOCULAR - CHI2_2DOF_95).abs() < 1e-12);
    }
}
