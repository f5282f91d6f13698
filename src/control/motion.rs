//! The planner, the PID and the MPC wired together: one control period in,
//! one (acceleration, steering) command out. The live loop and the simulator
//! both call exactly this.

use std::time::Duration;

use super::{
    Chassis, ControllerConfig, LateralError, LateralEstimator, LateralMeasurement, LateralMpc,
    LeadObservation, LeadTracker, SpeedPid, SpeedPlanner, SteeringLimits,
};
use crate::domain::ActionMatrix;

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
    /// Estimated tyre-road friction coefficient; None where nothing estimates it.
    pub road_friction: Option<f64>,
}

/// What the car believes about the road ahead: the planner's two road inputs.
/// Estimated from the camera frame (`SceneDescription::road`), the same way in
/// simulation and on the car.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RoadEstimate {
    pub visibility_m: f64,
    pub friction: f64,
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
    lead_tracker: LeadTracker,
    period_s: f64,
    last_steer: f64,
    mpc_failures: u64,
}

impl MotionController {
    pub fn new(cfg: &ControllerConfig, chassis: &Chassis) -> MotionController {
        MotionController {
            planner: SpeedPlanner::new(cfg.planner.clone()),
            pid: SpeedPid::new(cfg.pid.clone()),
            mpc: LateralMpc::new(&cfg.mpc, chassis),
            estimator: LateralEstimator::new(cfg.estimator.clone(), chassis),
            lead_tracker: LeadTracker::new(cfg.lead_tracker.clone()),
            period_s: cfg.control_period_s,
            last_steer: 0.0,
            mpc_failures: 0,
        }
    }

    /// Plans the steering within these bounds (the safety layer's, so
    /// that what the MPC plans is what the car may do). The first command's
    /// rate bound is one MPC step's: bounding it to one control period (the
    /// layer's per-frame rate) changed nothing measurable on the paper's
    /// scenarios under the lateral-jerk cap (session 22, tests/closed_loop.rs
    /// trips: peak errors within 0.01 m), and the actuator's lag and rate
    /// limit shape the command anyway.
    pub fn with_steering_limits(mut self, limits: SteeringLimits) -> MotionController {
        let step = self.mpc.step_s();
        self.mpc = self.mpc.with_limits(limits, step);
        self
    }

    /// The speed controller starts again from `accel` (after the driver
    /// held the accelerator); the steering's state is kept.
    pub(crate) fn resume_longitudinal(&mut self, accel: f64) {
        self.pid.reset(accel);
    }

    pub(crate) fn period_s(&self) -> f64 {
        self.period_s
    }

    pub(crate) fn mpc_failures(&self) -> u64 {
        self.mpc_failures
    }

    /// Restart from the given actuator state (start of a trip, re-engagement).
    pub(crate) fn reset(&mut self, accel: f64, steer: f64) {
        self.pid.reset(accel);
        self.estimator.reset();
        self.lead_tracker.reset();
        self.last_steer = steer;
    }

    /// Distances ahead (m) at which `Observation::curvature_ahead` is sampled.
    pub fn preview_distances(&self, speed_mps: f64) -> impl Iterator<Item = f64> + use<> {
        let v = speed_mps.max(1.0);
        let h = self.mpc.step_s();
        (0..self.mpc.horizon()).map(move |k| v * h * k as f64)
    }

    pub fn step(&mut self, obs: &Observation, m: &ActionMatrix) -> Command {
        let lead = self
            .lead_tracker
            .update(obs.lead, obs.speed_mps, self.period_s)
            .map(|l| self.planner.anticipate(l, self.lead_tracker.lead_accel()));
        let preview = self
            .preview_distances(obs.speed_mps)
            .zip(obs.curvature_ahead.iter().copied());
        let curve_limit = self
            .planner
            .curve_speed_limit(preview, obs.speed_mps, obs.road_friction);
        let v_ref = self.planner.reference(
            obs.target_speed_mps.min(curve_limit),
            obs.speed_mps,
            lead,
            obs.visibility_m,
            self.planner.time_headway(m.kp),
        );
        let accel = self.pid.step(v_ref, obs.speed_mps, m, self.period_s);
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
