//! The paper's motion controllers: a longitudinal PID on the speed error and a
//! lateral linear MPC solved as a QP, plus the speed planner that feeds the PID.
//! Each controller is a step `(state, reference, matrix) -> command`; its
//! settings come from `assets/control/controller.toml`.

mod estimator;
mod kalman;
mod lead_tracker;
mod motion;
mod mpc;
mod pid;
mod planner;
mod steering;

use serde::Deserialize;

pub use estimator::EstimatorSettings;
pub(crate) use estimator::{LateralEstimator, LateralMeasurement};
pub(crate) use lead_tracker::LeadTracker;
pub use lead_tracker::LeadTrackerSettings;
pub use motion::{Command, MotionController, Observation, RoadEstimate};
pub use mpc::{CondensedQp, LateralError, LateralMpc, MpcError, MpcSolution};
pub use pid::PidSettings;
pub(crate) use pid::SpeedPid;
pub(crate) use planner::SpeedPlanner;
pub use planner::{LeadObservation, PlannerSettings};
pub use steering::{LateralLimits, SteerBounds, SteeringLimits};

use crate::assets::{self, AssetError};

/// What the controllers know of the car they steer (from its vehicle file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chassis {
    pub wheelbase_m: f64,
    /// Road-wheel angle the tyres' slip adds per m/s² of lateral acceleration
    /// in a steady curve, rad/(m/s²): the car needs δ = (L + K v²) κ where
    /// the kinematic model says L κ (Rajamani, "Vehicle Dynamics and
    /// Control", Sec. 3.3; positive = understeer).
    pub understeer_gradient: f64,
    pub max_steer_rad: f64,
    pub max_steer_rate: f64,
}

impl Chassis {
    /// The wheelbase a kinematic model needs at speed `v` to turn as much as
    /// the car does in a steady curve. An oversteering car's would shrink to
    /// nothing at its critical speed; it is kept at half the wheelbase or more.
    pub(crate) fn effective_wheelbase(&self, v: f64) -> f64 {
        (self.wheelbase_m + self.understeer_gradient * v * v).max(0.5 * self.wheelbase_m)
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct MpcSettings {
    pub horizon: usize,
    pub step_s: f64,
    pub steer_tau_s: f64,
    pub steer_input_weight: f64,
    pub terminal_weight_factor: f64,
}

#[derive(Debug, Clone, Deserialize)]
pub struct ControllerConfig {
    pub control_period_s: f64,
    pub pid: PidSettings,
    pub mpc: MpcSettings,
    pub planner: PlannerSettings,
    pub estimator: EstimatorSettings,
    pub lead_tracker: LeadTrackerSettings,
}

impl ControllerConfig {
    pub fn shipped() -> Result<ControllerConfig, AssetError> {
        let c: ControllerConfig = assets::parse_toml(assets::CONTROLLER)?;
        let bad = |m: &str| AssetError::Invalid {
            path: assets::CONTROLLER.0.into(),
            message: m.into(),
        };
        if !(c.control_period_s > 0.0 && c.control_period_s <= 0.1) {
            return Err(bad("control_period_s must be in (0, 0.1] s"));
        }
        if c.mpc.horizon < 2 || c.mpc.step_s <= 0.0 || c.mpc.steer_tau_s <= 0.0 {
            return Err(bad(
                "mpc horizon >= 2, step_s > 0 and steer_tau_s > 0 are required",
            ));
        }
        if !(c.pid.accel_min < 0.0
            && c.pid.accel_max > 0.0
            && c.pid.jerk_min < 0.0
            && c.pid.jerk_max > 0.0)
        {
            return Err(bad("pid acceleration and jerk limits must bracket zero"));
        }
        if !(c.pid.gentle_below_kp > 0.0
            && c.pid.gentle_accel_floor > 0.0
            && c.pid.gentle_jerk_floor > 0.0)
        {
            return Err(bad(
                "pid gentle_below_kp and the gentle floors must be positive",
            ));
        }
        let pl = &c.planner;
        if !(pl.time_headway_s > 0.0
            && pl.relaxed_time_headway_s >= pl.time_headway_s
            && pl.relaxed_below_kp > pl.relaxed_at_kp
            && pl.relaxed_at_kp >= 0.0)
        {
            return Err(bad(
                "planner headways must be > 0 with the relaxed one >= the standard, \
                 and relaxed_below_kp > relaxed_at_kp >= 0",
            ));
        }
        let look = c.planner.lead_accel_lookahead_s;
        if !(look.is_finite() && (0.0..=5.0).contains(&look)) {
            return Err(bad("planner lead_accel_lookahead_s must be in [0, 5] s"));
        }
        let e = &c.estimator;
        if !(e.lateral_noise_m > 0.0
            && e.heading_noise_rad > 0.0
            && e.lateral_process_noise >= 0.0
            && e.heading_process_noise >= 0.0)
        {
            return Err(bad(
                "estimator measurement noises must be > 0 and process noises >= 0",
            ));
        }
        let t = &c.lead_tracker;
        if !(t.gap_noise_m > 0.0
            && t.speed_noise_mps > 0.0
            && t.jerk_noise >= 0.0
            && t.initial_accel_sigma_mps2 > 0.0
            && t.gate_sigmas > 0.0)
        {
            return Err(bad(
                "lead_tracker measurement noises and gate must be > 0, jerk noise >= 0",
            ));
        }
        Ok(c)
    }
}
