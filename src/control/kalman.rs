//! The Kalman correction step shared by the lateral estimator and the lead
//! tracker: both measure two quantities of a small state.

use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// Corrects the prediction (`x`, `p`) with a measurement `z = h x + v`,
/// v ~ N(0, `r`). None where the innovation covariance cannot be inverted or
/// the result is not finite; the caller then falls back to the measurement.
pub(super) fn correct<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    h: &SMatrix<f64, 2, N>,
    r: &Matrix2<f64>,
    z: &Vector2<f64>,
) -> Option<(SVector<f64, N>, SMatrix<f64, N, N>)> {
    let innovation_cov = h * p * h.transpose() + r;
    let k = p * h.transpose() * innovation_cov.try_inverse()?;
    let x_new = x + k * (z - h * x);
    let p_new = (SMatrix::<f64, N, N>::identity() - k * h) * p;
    x_new
        .iter()
        .chain(p_new.iter())
        .all(|v| v.is_finite())
        .then_some((x_new, p_new))
}
