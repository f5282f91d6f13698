//! The planner, the PID and the MPC wired together: one control period in,
//! one (acceleration, steering) command out. The live loop and the simulator
//! both call exactly this.

use std::time::Duration;

use super::{
    ControllerConfig, LateralError, LateralEstimator, LateralMeasurement, LateralMpc,
    LeadObservation, SpeedPid, SpeedPlanner,
};
use crate::policy::ActionMatrix;

/// What the controllers are told each period (measured, so possibly noisy).
#[derive(Debug, Clone)]
pub struct Observation {
    pub speed_mps: f64,
    pub target_speed_mps: f64,
    pub e_y: f64,
    pub e_psi: f64,
    pub steer: f64,
    /// Path curvature at the MPC's prediction points (see `MotionController::preview_distances`).
    pub curvature_ahead: Vec<f64>,
    pub lead: Option<LeadObservation>,
    pub visibility_m: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub accel: f64,
    pub steer: f64,
    pub v_ref: f64,
    pub mpc_solve_time: Duration,
    /// The MPC failed this period and the previous steering command was held.
    pub mpc_failed: bool,
}

pub struct MotionController {
    planner: SpeedPlanner,
    pid: SpeedPid,
    mpc: LateralMpc,
    estimator: LateralEstimator,
    period_s: f64,
    reference_accel_limit: f64,
    /// The reference after its rise limit, last period (None: start from the speed).
    shaped_reference: Option<f64>,
    last_steer: f64,
    mpc_failures: u64,
}

impl MotionController {
    pub fn new(
        cfg: &ControllerConfig,
        wheelbase_m: f64,
        max_steer_rad: f64,
        max_steer_rate: f64,
    ) -> MotionController {
        MotionController {
            planner: SpeedPlanner::new(cfg.planner.clone()),
            pid: SpeedPid::new(cfg.pid.clone()),
            mpc: LateralMpc::new(&cfg.mpc, wheelbase_m, max_steer_rad, max_steer_rate),
            estimator: LateralEstimator::new(
                cfg.estimator.clone(),
                wheelbase_m,
                cfg.mpc.understeer_gradient,
            ),
            period_s: cfg.control_period_s,
            reference_accel_limit: cfg.planner.reference_accel_limit,
            shaped_reference: None,
            last_steer: 0.0,
            mpc_failures: 0,
        }
    }

    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    pub fn mpc_failures(&self) -> u64 {
        self.mpc_failures
    }

    /// Restart from the given actuator state (start of a trip, re-engagement).
    pub fn reset(&mut self, accel: f64, steer: f64) {
        self.pid.reset(accel);
        self.estimator.reset();
        self.shaped_reference = None;
        self.last_steer = steer;
    }

    /// Distances ahead (m) at which `Observation::curvature_ahead` is sampled.
    pub fn preview_distances(&self, speed_mps: f64) -> impl Iterator<Item = f64> + use<> {
        let v = speed_mps.max(1.0);
        let h = self.mpc.step_s();
        (0..self.mpc.horizon()).map(move |k| v * h * k as f64)
    }

    /// The planner's reference with its rise limited to `reference_accel_limit`,
    /// and the acceleration that rise needs (the PID's feed-forward). A step in
    /// the target (a lead pulling away, the trip's start) then reaches the PID
    /// as a ramp the car can follow, so the gains shape how tightly the ramp is
    /// followed rather than how hard a speed-error step is attacked. Falls are
    /// passed at once: the planner lowers the reference for safety (a lead, the
    /// visible range) and that must never wait.
    fn shape_reference(&mut self, v_ref: f64, speed: f64) -> (f64, f64) {
        let dt = self.period_s;
        let previous = self.shaped_reference.unwrap_or(speed);
        let (shaped, feed_forward) = if v_ref > previous {
            let next = v_ref.min(previous + self.reference_accel_limit * dt);
            (next, (next - previous) / dt)
        } else {
            (v_ref, 0.0)
        };
        self.shaped_reference = Some(shaped);
        (shaped, feed_forward)
    }

    pub fn step(&mut self, obs: &Observation, m: &ActionMatrix) -> Command {
        let v_ref = self.planner.reference(
            obs.target_speed_mps,
            obs.speed_mps,
            obs.lead,
            obs.visibility_m,
        );
        let (shaped, feed_forward) = self.shape_reference(v_ref, obs.speed_mps);
        let accel =
            self.pid
                .step_with_feed_forward(shaped, obs.speed_mps, feed_forward, m, self.period_s);
        let (e_y, e_psi) = self.estimator.update(
            &LateralMeasurement {
                e_y: obs.e_y,
                e_psi: obs.e_psi,
                speed_mps: obs.speed_mps,
                steer_rad: obs.steer,
                curvature: obs.curvature_ahead.first().copied().unwrap_or(0.0),
            },
            self.period_s,
        );
        let err = LateralError {
            e_y,
            e_psi,
            steer: obs.steer,
            last_command: self.last_steer,
        };
        let (steer, solve_time, failed) =
            match self.mpc.solve(&err, obs.speed_mps, &obs.curvature_ahead, m) {
                Ok(sol) => (sol.steer_cmd, sol.solve_time, false),
                Err(e) => {
                    self.mpc_failures += 1;
                    tracing::warn!("MPC failed, holding steering: {e}");
                    (self.last_steer, Duration::ZERO, true)
                }
            };
        self.last_steer = steer;
        Command {
            accel,
            steer,
            v_ref,
            mpc_solve_time: solve_time,
            mpc_failed: failed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn controller() -> MotionController {
        MotionController::new(&ControllerConfig::shipped().unwrap(), 2.79, 0.45, 0.4)
    }

    #[test]
    fn the_reference_rises_at_the_limit_with_its_acceleration_fed_forward_and_falls_at_once() {
        let mut c = controller();
        let limit = ControllerConfig::shipped()
            .unwrap()
            .planner
            .reference_accel_limit;
        let dt = c.period_s();
        let mut last = 0.0;
        for k in 1..=50 {
            let (shaped, ff) = c.shape_reference(13.89, 0.0);
            assert!(
                (shaped - limit * dt * k as f64).abs() < 1e-9,
                "tick {k}: {shaped}"
            );
            assert!((ff - limit).abs() < 1e-9);
            last = shaped;
        }
        // The target comes within reach: the last step is partial, then it holds.
        let (near, _) = c.shape_reference(last + 0.01, 0.0);
        assert!((near - (last + 0.01)).abs() < 1e-12);
        assert_eq!(c.shape_reference(last + 0.01, 0.0).1, 0.0);
        // A lead brakes: the planner's lower reference passes unshaped.
        assert_eq!(c.shape_reference(1.0, 2.0), (1.0, 0.0));
        // After a reset the shaping starts again from the measured speed.
        c.reset(0.0, 0.0);
        let (from_speed, _) = c.shape_reference(13.89, 6.0);
        assert!((from_speed - (6.0 + limit * dt)).abs() < 1e-9);
    }
}
