//! The Kalman correction step shared by the lateral estimator and the lead
//! tracker: both measure two quantities of a small state.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// How a measurement `z = h x + v`, v ~ N(0, `r`), differs from the
/// prediction (`x`, `p`): the residual and its covariance. The lead tracker
/// gates on it before correcting.
pub(super) struct Innovation<const N: usize> {
    pub residual: Vector2<f64>,
    pub cov: Matrix2<f64>,
    h: SMatrix<f64, 2, N>,
}

pub(super) fn innovation<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    h: &SMatrix<f64, 2, N>,
    r: &Matrix2<f64>,
    z: &Vector2<f64>,
) -> Innovation<N> {
    Innovation {
        residual: z - h * x,
        cov: h * p * h.transpose() + r,
        h: *h,
    }
}

/// Corrects the prediction (`x`, `p`) with its innovation. None where the
/// innovation covariance cannot be inverted or the result is not finite; the
/// caller then falls back to the measurement.
pub(super) fn correct<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    nu: &Innovation<N>,
) -> Option<(SVector<f64, N>, SMatrix<f64, N, N>)> {
    let k = p * nu.h.transpose() * nu.cov.try_inverse()?;
    let x_new = x + k * nu.residual;
    let p_new = (SMatrix::<f64, N, N>::identity() - k * nu.h) * p;
    x_new
        .iter()
        .chain(p_new.iter())
        .all(|v| v.is_finite())
        .then_some((x_new, p_new))
}
