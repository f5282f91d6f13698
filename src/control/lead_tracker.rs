//! Lead-vehicle track for the speed planner: a Kalman filter on [gap, lead
//! speed, lead acceleration] with a constant-acceleration model of the lead,
//! as a radar tracker keeps (openpilot's radard filters each radar track for
//! the same reason). The planner turns the gap into a speed reference through
//! its gap gain, so every decimetre of raw radar noise would become a step in
//! the reference, and a stiff PID (a large Kp or Kd) would turn that into
//! jerk. A measurement the track cannot explain (another car cutting in, the
//! lead leaving the beam and a new one appearing) starts a new track.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use serde::Deserialize;

use super::{LeadObservation, kalman};

#[derive(Debug, Clone, Deserialize)]
pub struct LeadTrackerSettings {
    pub enabled: bool,
    /// Standard deviation of one gap measurement, m.
    pub gap_noise_m: f64,
    /// Standard deviation of one lead-speed measurement, m/s.
    pub speed_noise_mps: f64,
    /// Spectral density of the lead's unknown jerk, (m/s^3)/sqrt(Hz): how
    /// quickly the lead may change its acceleration without the track lagging.
    pub jerk_noise: f64,
    /// Spread of a new track's acceleration (it starts at zero), m/s^2.
    pub initial_accel_sigma_mps2: f64,
    /// A measurement further than this many standard deviations from the
    /// prediction (in gap or in speed) is a different vehicle: restart.
    pub gate_sigmas: f64,
}

/// Estimate [gap m, lead speed m/s, lead acceleration m/s^2] and its covariance.
type Track = (Vector3<f64>, Matrix3<f64>);

#[derive(Debug, Clone)]
pub(crate) struct LeadTracker {
    settings: LeadTrackerSettings,
    state: Option<Track>,
}

impl LeadTracker {
    pub fn new(settings: LeadTrackerSettings) -> LeadTracker {
        LeadTracker {
            settings,
            state: None,
        }
    }

    /// Forget the track (start of a trip, re-engagement).
    pub(crate) fn reset(&mut self) {
        self.state = None;
    }

    /// The tracked lead's acceleration, m/s² (0 without a track).
    pub(crate) fn lead_accel(&self) -> f64 {
        self.state.map_or(0.0, |(x, _)| x[2])
    }

    /// One period: the tracked lead after measurement `z` (None: no lead seen,
    /// which ends the track). `ego_speed` moves the predicted gap. Where there
    /// is no estimate (tracker disabled, a non-finite measurement) the
    /// measurement is passed through and the next one starts a new track.
    pub(crate) fn update(
        &mut self,
        z: Option<LeadObservation>,
        ego_speed: f64,
        dt: f64,
    ) -> Option<LeadObservation> {
        let Some(z) = z else {
            self.state = None;
            return None;
        };
        self.state = self.next_state(&z, ego_speed, dt);
        Some(self.state.map_or(z, |(x, _)| LeadObservation {
            gap_m: x[0],
            speed_mps: x[1].max(0.0),
        }))
    }

    fn next_state(&self, z: &LeadObservation, ego_speed: f64, dt: f64) -> Option<Track> {
        let s = &self.settings;
        let measured = Vector2::new(z.gap_m, z.speed_mps);
        if !s.enabled || !measured.iter().all(|v| v.is_finite()) {
            return None;
        }
        let r = Matrix2::new(s.gap_noise_m.powi(2), 0.0, 0.0, s.speed_noise_mps.powi(2));
        let h = Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        // A new track: gap and speed as measured, acceleration unknown (zero,
        // with the spread of the lead's acceleration limits).
        let mut p0 = Matrix3::zeros();
        p0.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
        p0[(2, 2)] = s.initial_accel_sigma_mps2.powi(2);
        let fresh = Some((Vector3::new(z.gap_m, z.speed_mps, 0.0), p0));
        let Some((x, p)) = self.state else {
            return fresh;
        };
        // Constant lead acceleration; the gap closes at the ego's speed.
        let f = Matrix3::new(1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        let predicted = f * x - Vector3::new(ego_speed.max(0.0) * dt, 0.0, 0.0);
        // Continuous white-noise jerk, integrated over one period.
        let q = s.jerk_noise.powi(2)
            * Matrix3::new(
                dt.powi(5) / 20.0,
                dt.powi(4) / 8.0,
                dt.powi(3) / 6.0,
                dt.powi(4) / 8.0,
                dt.powi(3) / 3.0,
                dt.powi(2) / 2.0,
                dt.powi(3) / 6.0,
                dt.powi(2) / 2.0,
                dt,
            );
        let p_pred = f * p * f.transpose() + q;
        let nu = kalman::innovation(&predicted, &p_pred, &h, &r, &measured);
        let outside_gate =
            (0..2).any(|i| nu.residual[i].abs() > s.gate_sigmas * nu.cov[(i, i)].max(0.0).sqrt());
        if outside_gate {
            return fresh;
        }
        kalman::correct(&predicted, &p_pred, &nu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerConfig;
    use crate::sim::Rng;

    fn tracker() -> LeadTracker {
        LeadTracker::new(ControllerConfig::shipped().unwrap().lead_tracker)
    }

    fn rms(xs: &[f64]) -> f64 {
        (xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64).sqrt()
    }

    fn seen(gap_m: f64, speed_mps: f64) -> Option<LeadObservation> {
        Some(LeadObservation { gap_m, speed_mps })
    }

    /// The paper's lead: from standstill at 1.26 m/s^2 to 12.5 m/s, 30 m ahead of
    /// an ego that follows at 8 m/s; radar noise as in rain (0.5 m, 0.08 m/s).
    /// The track must remove most of the noise and keep up with the lead's
    /// acceleration and with its stop accelerating.
    #[test]
    fn removes_most_of_the_noise_and_keeps_up_with_an_accelerating_lead() {
        let mut tr = tracker();
        let mut rng = Rng::new(11);
        let dt = 0.02;
        let (ego, mut lead_v, mut gap) = (8.0, 0.0f64, 30.0);
        let (mut raw, mut est, mut speed_err) = (vec![], vec![], vec![]);
        for k in 0..1500 {
            lead_v = (lead_v + 1.26 * dt).min(12.5);
            gap += (lead_v - ego) * dt;
            let z = seen(gap + 0.5 * rng.normal(), lead_v + 0.08 * rng.normal());
            let out = tr.update(z, ego, dt).unwrap();
            if k > 100 {
                raw.push(z.unwrap().gap_m - gap);
                est.push(out.gap_m - gap);
                speed_err.push(out.speed_mps - lead_v);
            }
        }
        assert!(
            rms(&est) < 0.4 * rms(&raw),
            "gap noise {} m tracked vs {} m measured",
            rms(&est),
            rms(&raw)
        );
        let worst = speed_err.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        assert!(worst < 0.25, "lead speed off by up to {worst} m/s");
    }

    /// Another car cutting in 12 m ahead of a tracked lead at 30 m: the first
    /// measurement of it is taken as it is, not averaged with the old track.
    #[test]
    fn a_measurement_outside_the_gate_starts_a_new_track() {
        let mut tr = tracker();
        for _ in 0..200 {
            tr.update(seen(30.0, 10.0), 10.0, 0.02);
        }
        let cut_in = tr.update(seen(12.0, 8.0), 10.0, 0.02).unwrap();
        assert_eq!((cut_in.gap_m, cut_in.speed_mps), (12.0, 8.0));
    }

    #[test]
    fn no_lead_ends_the_track_and_bad_numbers_pass_through() {
        let mut tr = tracker();
        for _ in 0..50 {
            tr.update(seen(20.0, 10.0), 10.0, 0.02);
        }
        assert_eq!(tr.update(None, 10.0, 0.02), None);
        // The next lead starts afresh, exactly as measured.
        assert_eq!(tr.update(seen(21.0, 9.0), 10.0, 0.02), seen(21.0, 9.0));
        // A non-finite measurement reaches the planner's own checks unchanged.
        let nan = tr.update(seen(f64::NAN, 9.0), 10.0, 0.02).unwrap();
        assert!(nan.gap_m.is_nan());
        assert_eq!(tr.update(seen(19.0, 9.0), 10.0, 0.02), seen(19.0, 9.0));
    }

    #[test]
    fn disabled_passes_measurements_through() {
        let mut c = ControllerConfig::shipped().unwrap().lead_tracker;
        c.enabled = false;
        let mut tr = LeadTracker::new(c);
        for g in [20.0, 25.0, 18.0] {
            assert_eq!(tr.update(seen(g, 7.0), 10.0, 0.02), seen(g, 7.0));
        }
    }
}
