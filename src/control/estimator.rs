//! Lateral state estimate for the MPC: a Kalman filter on [e_y, e_psi] that
//! predicts with the kinematic error model whose linearisation the MPC plans
//! with (driven by the measured road-wheel angle and the path curvature under
//! the car; the steering lag needs no state here, the angle is measured) and
//! corrects with the noisy lane measurement. Without it every centimetre of
//! sensor noise reaches the QP's initial state, and a matrix with a large W_l
//! or a small W_s turns that noise into steering and lateral jerk.

use nalgebra::{Matrix2, Vector2};
use serde::Deserialize;

use super::{Chassis, kalman};

#[derive(Debug, Clone, Deserialize)]
pub struct EstimatorSettings {
    pub enabled: bool,
    /// Standard deviation of one lateral-offset measurement, m.
    pub lateral_noise_m: f64,
    /// Standard deviation of one heading-error measurement, rad.
    pub heading_noise_rad: f64,
    /// Random-walk intensity of what the model does not know about e_y, m/sqrt(s).
    pub lateral_process_noise: f64,
    /// Random-walk intensity of what the model does not know about e_psi
    /// (tyre-slip transients, curvature changes), rad/sqrt(s).
    pub heading_process_noise: f64,
}

/// What the estimator is told each period.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LateralMeasurement {
    pub e_y: f64,
    pub e_psi: f64,
    pub speed_mps: f64,
    pub steer_rad: f64,
    /// Path curvature at the car, 1/m.
    pub curvature: f64,
}

#[derive(Debug, Clone)]
pub(crate) struct LateralEstimator {
    settings: EstimatorSettings,
    chassis: Chassis,
    state: Option<(Vector2<f64>, Matrix2<f64>)>,
}

impl LateralEstimator {
    pub fn new(settings: EstimatorSettings, chassis: &Chassis) -> LateralEstimator {
        LateralEstimator {
            settings,
            chassis: *chassis,
            state: None,
        }
    }

    /// Forget the estimate (start of a trip, re-engagement): the next
    /// measurement is taken as it is.
    pub(crate) fn reset(&mut self) {
        self.state = None;
    }

    /// One period: the estimate of (e_y, e_psi) after measurement `z`. Where
    /// there is none (filter disabled, a non-finite measurement, a degenerate
    /// covariance) the measurement is passed through as it is and the next
    /// finite one starts the estimate afresh.
    pub(crate) fn update(&mut self, z: &LateralMeasurement, dt: f64) -> (f64, f64) {
        self.state = self.next_state(z, dt);
        self.state.map_or((z.e_y, z.e_psi), |(x, _)| (x[0], x[1]))
    }

    /// Predict with the kinematic error model and correct with `z`; the first
    /// finite measurement is taken as it is, with the measurement covariance.
    fn next_state(&self, z: &LateralMeasurement, dt: f64) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let s = &self.settings;
        let measured = Vector2::new(z.e_y, z.e_psi);
        if !s.enabled || !measured.iter().all(|v| v.is_finite()) {
            return None;
        }
        let r = Matrix2::new(
            s.lateral_noise_m.powi(2),
            0.0,
            0.0,
            s.heading_noise_rad.powi(2),
        );
        let Some((x, p)) = self.state else {
            return Some((measured, r));
        };
        let v = z.speed_mps.max(0.0);
        let predicted = Vector2::new(
            x[0] + v * dt * x[1].sin(),
            x[1] + v * dt * (z.steer_rad.tan() / self.chassis.effective_wheelbase(v) - z.curvature),
        );
        let f = Matrix2::new(1.0, v * dt * x[1].cos(), 0.0, 1.0);
        let q = Matrix2::new(
            s.lateral_process_noise.powi(2) * dt,
            0.0,
            0.0,
            s.heading_process_noise.powi(2) * dt,
        );
        let p_pred = f * p * f.transpose() + q;
        // The innovation covariance is positive definite (R > 0), so the
        // inverse exists; a degenerate setting falls back to the measurement.
        let nu = kalman::innovation(&predicted, &p_pred, &Matrix2::identity(), &r, &measured);
        kalman::correct(&predicted, &p_pred, &nu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerConfig;
    use crate::sim::Rng;

    fn estimator() -> LateralEstimator {
        let c = ControllerConfig::shipped().unwrap();
        LateralEstimator::new(
            c.estimator,
            &crate::sim::VehicleParams::shipped().unwrap().chassis(),
        )
    }

    fn rms(xs: &[f64]) -> f64 {
        (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
    }

    /// A car driving straight with a constant small heading error: e_y grows
    /// linearly. The estimate must follow that ramp without lag and with far
    /// less noise than the measurement.
    #[test]
    fn removes_most_of_the_noise_without_lagging_a_drift() {
        let mut est = estimator();
        let mut rng = Rng::new(7);
        let (v, dt, e_psi) = (8.0, 0.02, 0.01);
        let (mut raw_err, mut est_err) = (vec![], vec![]);
        for k in 0..1500 {
            let truth = v * e_psi * k as f64 * dt;
            let z = LateralMeasurement {
                e_y: truth + 0.05 * rng.normal(),
                e_psi: e_psi + 0.004 * rng.normal(),
                speed_mps: v,
                steer_rad: 0.0,
                curvature: 0.0,
            };
            let (y, _) = est.update(&z, dt);
            if k > 250 {
                raw_err.push(z.e_y - truth);
                est_err.push(y - truth);
            }
        }
        let mean_lag = est_err.iter().sum::<f64>() / est_err.len() as f64;
        assert!(
            mean_lag.abs() < 0.01,
            "estimate lags the drift by {mean_lag} m"
        );
        assert!(
            rms(&est_err) < 0.4 * rms(&raw_err),
            "noise {} m through the filter vs {} m measured",
            rms(&est_err),
            rms(&raw_err)
        );
    }

    /// In a curve the measured steering explains the heading change: a car
    /// steering exactly what the curve needs keeps a zero heading error, and the
    /// filter must not invent one.
    #[test]
    fn predicts_with_the_steering_the_curve_needs() {
        let mut est = estimator();
        let (v, kappa): (f64, f64) = (8.33, 1.0 / 23.89);
        let chassis = crate::sim::VehicleParams::shipped().unwrap().chassis();
        let steer = (chassis.effective_wheelbase(v) * kappa).atan();
        for _ in 0..500 {
            let (y, psi) = est.update(
                &LateralMeasurement {
                    e_y: 0.0,
                    e_psi: 0.0,
                    speed_mps: v,
                    steer_rad: steer,
                    curvature: kappa,
                },
                0.02,
            );
            assert!(y.abs() < 1e-9 && psi.abs() < 1e-9, "{y} {psi}");
        }
    }

    #[test]
    fn a_non_finite_measurement_is_passed_through_and_the_estimate_restarts() {
        let mut est = estimator();
        let z = |e_y| LateralMeasurement {
            e_y,
            e_psi: 0.0,
            speed_mps: 5.0,
            steer_rad: 0.0,
            curvature: 0.0,
        };
        est.update(&z(0.2), 0.02);
        let (y, _) = est.update(&z(f64::NAN), 0.02);
        assert!(y.is_nan(), "the MPC must see (and refuse) the bad input");
        // After the gap the first measurement is taken as it is.
        assert_eq!(est.update(&z(-0.3), 0.02).0, -0.3);
    }

    #[test]
    fn disabled_passes_measurements_through() {
        let mut c = ControllerConfig::shipped().unwrap().estimator;
        c.enabled = false;
        let mut est =
            LateralEstimator::new(c, &crate::sim::VehicleParams::shipped().unwrap().chassis());
        for e in [0.1, -0.2, 0.3] {
            let z = LateralMeasurement {
                e_y: e,
                e_psi: e / 10.0,
                speed_mps: 5.0,
                steer_rad: 0.0,
                curvature: 0.0,
            };
            assert_eq!(est.update(&z, 0.02), (e, e / 10.0));
        }
    }
}
