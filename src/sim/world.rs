//! The one simulated world: the car's dynamics, the lead vehicle, the ground
//! truth the metrics read, and the sensors the car sees it through. The
//! in-process trip and the drive-by-wire CAN node both drive this, so a trip
//! over CAN and one in-process are the same physics and the same noise.

use serde::Serialize;

use super::path::{self, Projection};
use super::vehicle::Actuators;
use super::{LeadVehicle, Rng, Scenario, VehicleParams, VehicleSim, VehicleState, WeatherEffects};
use crate::control::{
    LeadObservation, MotionController, Observation, PlannerSettings, RoadEstimate,
};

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

/// Where the car truly is now, relative to the road and the lead.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Truth {
    pub state: VehicleState,
    /// Rear-axle centre, the reference point of controllers and metrics.
    pub rear_axle: (f64, f64),
    pub on_reference: Projection,
    pub on_road: Projection,
    /// (gap, ego speed − lead speed) when a lead overlaps the ego laterally
    /// and is not behind it: the conflict TTC and collisions are measured on.
    pub lead: Option<(f64, f64)>,
}

/// What the car's sensors report in one period: wheel-speed odometry, the
/// INS (rear-axle position, heading, course slip), the steering angle and
/// the radar's lead in the ego lane. The DBW node puts these on CAN; the
/// in-process trip hands them to the same perception the live loop runs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Readings {
    pub speed_mps: f64,
    pub steer_rad: f64,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub course_slip: f64,
    /// (gap, speed) of a lead in the ego lane within sight.
    pub lead: Option<(f64, f64)>,
}

/// The car, the lead and the weather's sensor noise, stepped together.
pub(crate) struct World {
    scenario: Scenario,
    params: VehicleParams,
    effects: WeatherEffects,
    car: VehicleSim,
    lead: Option<LeadVehicle>,
    rng: Rng,
    reference_hint: usize,
    road_hint: usize,
    time: f64,
}

impl World {
    pub fn new(
        scenario: Scenario,
        params: VehicleParams,
        effects: WeatherEffects,
        seed: u64,
    ) -> World {
        let lead = scenario
            .lead
            .as_ref()
            .map(|spec| LeadVehicle::new(spec, params.cg_to_rear_m(), params.length_m));
        World {
            car: VehicleSim::new(
                params.clone(),
                scenario.initial_state(&params),
                effects.friction,
            ),
            scenario,
            params,
            effects,
            lead,
            rng: Rng::new(seed),
            reference_hint: 0,
            road_hint: 0,
            time: 0.0,
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn state(&self) -> VehicleState {
        self.car.state
    }

    /// Scenario time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The car takes `cmd` and the world moves on by `dt`.
    pub(crate) fn advance(&mut self, cmd: Actuators, dt: f64) {
        self.car.command(cmd);
        self.car.advance(dt);
        if let Some(l) = self.lead.as_mut() {
            l.step(dt);
        }
        self.time += dt;
    }

    /// Where the car is now. Controllers and metrics use the rear-axle centre
    /// as the vehicle's reference point, as Autoware does (base_link): the
    /// kinematic error model the MPC predicts with has no side slip there.
    pub(crate) fn truth(&mut self) -> Truth {
        let st = self.car.state;
        let lr = self.params.cg_to_rear_m();
        let (rx, ry) = (st.x - lr * st.psi.cos(), st.y - lr * st.psi.sin());
        let on_reference = self
            .scenario
            .reference
            .project(rx, ry, st.psi, self.reference_hint);
        let on_road = self.scenario.road.project(rx, ry, st.psi, self.road_hint);
        self.reference_hint = on_reference.index;
        self.road_hint = on_road.index;
        let lead = self
            .lead_in_path(&on_road)
            .and_then(|(gap, speed)| (gap > -self.params.length_m).then_some((gap, st.vx - speed)));
        Truth {
            state: st,
            rear_axle: (rx, ry),
            on_reference,
            on_road,
            lead,
        }
    }

    /// (gap, speed) of the lead when it overlaps the ego laterally.
    fn lead_in_path(&self, on_road: &Projection) -> Option<(f64, f64)> {
        let lr = self.params.cg_to_rear_m();
        self.lead.as_ref().and_then(|l| {
            let lane = l.spec.lane as f64 * self.scenario.lane_width_m;
            let overlaps = (on_road.e_y - lane).abs() < self.params.overlap_width_m();
            let gap = l.s - (on_road.s + lr) - self.params.length_m;
            overlaps.then_some((gap, l.speed))
        })
    }

    /// The sensors' view of `truth`, with the weather's noise; a lead beyond
    /// the visible range is not seen. (The draws come in a fixed order:
    /// speed, position x and y, heading, gap.)
    pub(crate) fn sense(&mut self, truth: &Truth) -> Readings {
        let fx = self.effects;
        let st = truth.state;
        let lr = self.params.cg_to_rear_m();
        let speed_mps = (st.vx + self.rng.normal() * fx.speed_noise_mps).max(0.0);
        let x = truth.rear_axle.0 + self.rng.normal() * fx.lateral_noise_m;
        let y = truth.rear_axle.1 + self.rng.normal() * fx.lateral_noise_m;
        let heading = path::wrap_angle(st.psi) + self.rng.normal() * fx.heading_noise_rad;
        // Heading error of the rear axle's velocity (course), as an INS
        // reports it: the kinematic error model is exact for the course, while
        // the body heading differs from it by the side-slip angle in a curve.
        let course_slip = if st.vx > 0.5 {
            (st.vy - lr * st.r).atan2(st.vx)
        } else {
            0.0
        };
        let lead = self
            .lead_in_path(&truth.on_road)
            .filter(|(gap, _)| *gap > 0.0 && *gap <= fx.visibility_m);
        let lead =
            lead.map(|(gap, speed)| ((gap + self.rng.normal() * fx.gap_noise_m).max(0.0), speed));
        Readings {
            speed_mps,
            steer_rad: st.steer,
            x,
            y,
            heading,
            course_slip,
            lead,
        }
    }

    /// The ground truth of the period that just ended, for the metrics.
    pub fn sample(&self, truth: &Truth, cmd: Actuators, v_ref: f64) -> Sample {
        let st = truth.state;
        let lr = self.params.cg_to_rear_m();
        // Velocity of the reference point across the lane (road frame): the
        // rear axle moves at (vx, vy − lr·r) in the body frame.
        let (sin_e, cos_e) = truth.on_road.e_psi.sin_cos();
        Sample {
            t: self.time,
            s: truth.on_road.s,
            vx: st.vx,
            vy: st.vy,
            v_lateral: st.vx * sin_e + (st.vy - lr * st.r) * cos_e,
            ax: st.ax,
            ay: st.ay,
            steer: st.steer,
            accel_cmd: cmd.accel,
            steer_cmd: cmd.steer,
            v_ref,
            e_y: truth.on_reference.e_y,
            road_lateral: truth.on_road.e_y,
            lead_gap: truth.lead.map(|g| g.0),
            closing_speed: truth.lead.map(|g| g.1),
        }
    }

    /// How the trip ends at `truth`, if it does: off the road (the body's
    /// outer edge, half the width plus the yaw-induced overhang, past the
    /// edge by the kerb margin), into the lead, or at the end of the route.
    pub fn outcome(&self, truth: &Truth) -> Option<TripEnd> {
        let (edge_lo, edge_hi) = self.scenario.road_edges();
        let on_road = &truth.on_road;
        let half =
            0.5 * self.params.width_m + 0.5 * self.params.length_m * on_road.e_psi.sin().abs();
        let margin = self.params.side_margin_m;
        if on_road.e_y - half < edge_lo - margin || on_road.e_y + half > edge_hi + margin {
            Some(TripEnd::OffRoad)
        } else if truth.lead.is_some_and(|(g, _)| g <= 0.0) {
            Some(TripEnd::Collision)
        } else if on_road.s >= self.scenario.road.length() - ROUTE_END_MARGIN_M {
            Some(TripEnd::Completed)
        } else {
            None
        }
    }
}

/// The route counts as done this far before its end, m (the controller
/// stops commanding there; our choice, a fraction of a car's length).
pub(crate) const ROUTE_END_MARGIN_M: f64 = 0.5;

/// The car side's view of the world: sensor readings → the controller's
/// observation. The in-process trip and the live loop on CAN both run this,
/// so the lead rule and the road inputs are one piece of code.
pub(crate) struct Perception<'a> {
    pub scenario: &'a Scenario,
    pub vehicle: &'a VehicleParams,
    pub planner: &'a PlannerSettings,
    /// What the camera's scene reading says of the road; None before any.
    pub road: Option<RoadEstimate>,
}

/// What perception made of one period's readings.
pub(crate) struct Perceived {
    pub observation: Observation,
    pub on_reference: Projection,
    pub on_road: Projection,
}

/// Visibility assumed before any scene is read: the clear-day perception
/// range of assets/scene/reading.toml.
pub(crate) const VISIBILITY_UNREAD_M: f64 = 200.0;

impl Perception<'_> {
    /// Projects the INS position onto the map and builds the observation;
    /// `hint` is where the last projection landed (the next starts there).
    pub(crate) fn observe(
        &self,
        readings: &Readings,
        ctrl: &MotionController,
        hint: &mut (usize, usize),
    ) -> Perceived {
        let sc = self.scenario;
        let r = readings;
        let on_reference = sc.reference.project(r.x, r.y, r.heading, hint.0);
        let on_road = sc.road.project(r.x, r.y, r.heading, hint.1);
        *hint = (on_reference.index, on_road.index);
        let curvature_ahead = ctrl
            .preview_distances(r.speed_mps)
            .map(|d| sc.reference.at(on_reference.s + d).kappa)
            .collect();
        let observation = Observation {
            speed_mps: r.speed_mps,
            target_speed_mps: sc.target_speed_mps,
            e_y: on_reference.e_y,
            e_psi: path::wrap_angle(on_reference.e_psi + r.course_slip),
            steer: r.steer_rad,
            curvature_ahead,
            lead: self.lead_to_follow(r, on_road.s, on_road.e_y),
            visibility_m: self.road.map_or(VISIBILITY_UNREAD_M, |e| e.visibility_m),
            road_friction: self.road.map(|e| e.friction),
        };
        Perceived {
            observation,
            on_reference,
            on_road,
        }
    }

    /// The radar's lead, if the planner should follow it: where the plan
    /// keeps us in its lane when we would catch up with it (a lane-change plan
    /// moves us away first), or when it is already close.
    fn lead_to_follow(&self, r: &Readings, road_s: f64, e_y: f64) -> Option<LeadObservation> {
        let lr = self.vehicle.cg_to_rear_m();
        r.lead.and_then(|(gap, speed)| {
            let closing = r.speed_mps - speed;
            let close = self.planner.lead_is_close(gap, closing);
            let meet = if closing > 0.1 {
                road_s + lr + speed * gap / closing
            } else {
                road_s + gap
            };
            let horizon = road_s + self.planner.lead_meet_horizon_m;
            let stays = (self.scenario.reference_offset(meet.min(horizon)) - e_y).abs()
                < 0.5 * self.scenario.lane_width_m;
            (close || stays).then_some(LeadObservation {
                gap_m: gap,
                speed_mps: speed,
            })
        })
    }
}
