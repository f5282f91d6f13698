//! One closed-loop trip in-process: scenario + weather + matrix in, a log of
//! what the car did out. The sensor model adds the weather's noise and hides a
//! lead vehicle beyond the visible range.

use std::time::Duration;

use serde::Serialize;

use super::path;
use super::vehicle::Actuators;
use super::{
    LeadVehicle, Rng, Scenario, VehicleParams, VehicleSim, VehicleState, Weather, WeatherEffects,
};
use crate::control::{
    ControllerConfig, LeadObservation, MotionController, Observation, RoadEstimate,
};
use crate::domain::ActionMatrix;

#[derive(Debug, Clone)]
pub struct TripSetup<'a> {
    pub scenario: &'a Scenario,
    pub weather: Weather,
    pub effects: WeatherEffects,
    pub matrix: ActionMatrix,
    pub vehicle: &'a VehicleParams,
    pub controller: &'a ControllerConfig,
    pub seed: u64,
    /// What the car believes of the road (from its camera's scene reading),
    /// the planner's input; the weather's true friction drives the tyres.
    pub road: RoadEstimate,
}

/// Ground truth at the end of one control period.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Sample {
    pub t: f64,
    /// Arc length along the road, m.
    pub s: f64,
    /// Body-frame velocities, m/s.
    pub vx: f64,
    pub vy: f64,
    /// Velocity across the road (road frame), m/s.
    pub v_lateral: f64,
    /// Body-frame accelerations (what an IMU and a passenger feel), m/s^2.
    pub ax: f64,
    pub ay: f64,
    pub steer: f64,
    pub accel_cmd: f64,
    pub steer_cmd: f64,
    pub v_ref: f64,
    /// Lateral error of the rear-axle centre from the reference path, m.
    pub e_y: f64,
    /// Lateral position in the road frame (from the lane-0 centre), m.
    pub road_lateral: f64,
    /// Bumper-to-bumper gap to a lead vehicle in the ego's path, m.
    pub lead_gap: Option<f64>,
    /// Ego speed minus lead speed when a lead is in the path, m/s.
    pub closing_speed: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TripEnd {
    Completed,
    Timeout,
    Collision,
    OffRoad,
}

#[derive(Debug, Clone)]
pub struct TripLog {
    pub scenario: String,
    pub weather: Weather,
    pub matrix: ActionMatrix,
    pub period_s: f64,
    pub samples: Vec<Sample>,
    pub end: TripEnd,
    pub mpc_failures: u64,
    pub mpc_solve_time_max: Duration,
}

pub fn run_trip(setup: &TripSetup<'_>) -> TripLog {
    let sc = setup.scenario;
    let vp = setup.vehicle;
    let fx = setup.effects;
    let mut rng = Rng::new(setup.seed);
    let mut car = VehicleSim::new(vp.clone(), sc.initial_state(vp), fx.friction);
    let mut ctrl = MotionController::new(setup.controller, &vp.chassis());
    ctrl.reset(0.0, 0.0);
    let mut lead = sc
        .lead
        .as_ref()
        .map(|spec| LeadVehicle::new(spec, vp.cg_to_rear_m(), vp.length_m));
    let dt = ctrl.period_s();
    let planner = &setup.controller.planner;
    let steps = (sc.max_time_s / dt).ceil() as usize;
    let road_end = sc.road.length();
    let (edge_lo, edge_hi) = sc.road_edges();
    let mut samples = Vec::with_capacity(steps);
    let (mut ref_hint, mut road_hint) = (0usize, 0usize);
    let mut end = TripEnd::Timeout;
    let mut solve_max = Duration::ZERO;

    // Controllers and metrics use the rear-axle centre as the vehicle's reference
    // point, as Autoware does (base_link): the kinematic error model the MPC
    // predicts with has no side slip there.
    let lr = vp.cg_to_rear_m();
    let rear_axle = |st: &VehicleState| (st.x - lr * st.psi.cos(), st.y - lr * st.psi.sin());

    for step in 0..steps {
        let st = car.state;
        let (rx, ry) = rear_axle(&st);
        let on_ref = sc.reference.project(rx, ry, st.psi, ref_hint);
        let on_road = sc.road.project(rx, ry, st.psi, road_hint);
        ref_hint = on_ref.index;
        road_hint = on_road.index;

        // The lead is a conflict (for TTC and collisions) when it is ahead and
        // overlaps the ego laterally now.
        let overlap = vp.width_m + 0.3;
        let lead_truth = lead.as_ref().and_then(|l| {
            let lat = l.spec.lane as f64 * sc.lane_width_m;
            let gap = l.s - (on_road.s + lr) - vp.length_m;
            let overlaps = (on_road.e_y - lat).abs() < overlap;
            (overlaps && gap > -vp.length_m).then_some((gap, l.speed))
        });
        // The planner follows it only if the ego will still share its lane where
        // it would catch up (a lane-change plan moves the ego away first), or if
        // it is already close: a time-to-collision under 3 s always counts.
        let plan_relevant = lead.as_ref().is_some_and(|l| {
            let Some((gap, speed)) = lead_truth else {
                return false;
            };
            let closing = st.vx - speed;
            if planner.lead_is_close(gap, closing) {
                return true;
            }
            let meet_s = if closing > 0.1 {
                l.s + speed * gap.max(0.0) / closing
            } else {
                l.s
            };
            let lat = l.spec.lane as f64 * sc.lane_width_m;
            (sc.reference_offset(meet_s.min(l.s + planner.lead_meet_horizon_m)) - lat).abs()
                < overlap
        });
        let perceived = lead_truth
            .filter(|_| plan_relevant)
            .and_then(|(gap, speed)| {
                (gap <= fx.visibility_m).then(|| LeadObservation {
                    gap_m: gap + rng.normal() * fx.gap_noise_m,
                    speed_mps: (speed + rng.normal() * 2.0 * fx.speed_noise_mps).max(0.0),
                })
            });
        let speed_meas = (st.vx + rng.normal() * fx.speed_noise_mps).max(0.0);
        let curvature_ahead = ctrl
            .preview_distances(speed_meas)
            .map(|d| sc.reference.at(on_ref.s + d).kappa)
            .collect();
        // Heading error of the rear axle's velocity (course), as an INS reports
        // it: the kinematic error model is exact for the course, while the body
        // heading differs from it by the side-slip angle in a curve.
        let slip_rear = if st.vx > 0.5 {
            (st.vy - lr * st.r).atan2(st.vx)
        } else {
            0.0
        };
        let obs = Observation {
            speed_mps: speed_meas,
            target_speed_mps: sc.target_speed_mps,
            e_y: on_ref.e_y + rng.normal() * fx.lateral_noise_m,
            e_psi: path::wrap_angle(on_ref.e_psi + slip_rear) + rng.normal() * fx.heading_noise_rad,
            steer: st.steer,
            curvature_ahead,
            lead: perceived,
            visibility_m: setup.road.visibility_m,
            road_friction: Some(setup.road.friction),
        };
        let cmd = ctrl.step(&obs, &setup.matrix);
        solve_max = solve_max.max(cmd.mpc_solve_time);
        car.command(Actuators {
            accel: cmd.accel,
            steer: cmd.steer,
        });
        car.advance(dt);
        if let Some(l) = lead.as_mut() {
            l.step(dt);
        }

        let st = car.state;
        let (rx, ry) = rear_axle(&st);
        let on_road = sc.road.project(rx, ry, st.psi, road_hint);
        let on_ref = sc.reference.project(rx, ry, st.psi, ref_hint);
        // Velocity of the reference point across the lane (road frame): the
        // rear axle moves at (vx, vy − lr·r) in the body frame.
        let (sin_e, cos_e) = on_road.e_psi.sin_cos();
        let v_lateral = st.vx * sin_e + (st.vy - lr * st.r) * cos_e;
        let gap_now = lead_truth.and_then(|_| {
            lead.as_ref()
                .map(|l| (l.s - (on_road.s + lr) - vp.length_m, st.vx - l.speed))
        });
        samples.push(Sample {
            t: (step + 1) as f64 * dt,
            s: on_road.s,
            vx: st.vx,
            vy: st.vy,
            v_lateral,
            ax: st.ax,
            ay: st.ay,
            steer: st.steer,
            accel_cmd: cmd.accel,
            steer_cmd: cmd.steer,
            v_ref: cmd.v_ref,
            e_y: on_ref.e_y,
            road_lateral: on_road.e_y,
            lead_gap: gap_now.map(|g| g.0),
            closing_speed: gap_now.map(|g| g.1),
        });
        // The body's outer edge (half the width plus the yaw-induced overhang).
        let half = 0.5 * vp.width_m + 0.5 * vp.length_m * on_road.e_psi.sin().abs();
        if on_road.e_y - half < edge_lo - 0.3 || on_road.e_y + half > edge_hi + 0.3 {
            end = TripEnd::OffRoad;
            break;
        }
        if gap_now.is_some_and(|(g, _)| g <= 0.0) {
            end = TripEnd::Collision;
            break;
        }
        if on_road.s >= road_end - 0.5 {
            end = TripEnd::Completed;
            break;
        }
    }
    TripLog {
        scenario: sc.name.clone(),
        weather: setup.weather,
        matrix: setup.matrix,
        period_s: dt,
        samples,
        end,
        mpc_failures: ctrl.mpc_failures(),
        mpc_solve_time_max: solve_max,
    }
}
