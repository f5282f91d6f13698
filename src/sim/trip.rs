//! One closed-loop trip in-process: scenario + weather + matrix in, a log of
//! what the car did out. The world (physics, lead, sensor noise) and the car's
//! perception are the ones a trip over CAN runs; only the bus is left out.

use std::time::Duration;

use super::vehicle::Actuators;
use super::world::{Perception, World};
use super::{Sample, Scenario, TripEnd, VehicleParams, Weather, WeatherEffects};
use crate::control::{ControllerConfig, MotionController, RoadEstimate, SteeringLimits};
use crate::domain::{ActionMatrix, ScenarioKind};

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
    /// The safety layer's steering bounds, as a trip over CAN has them: the
    /// MPC plans within them and every command is held to them. None: the
    /// actuator's own limits only.
    pub steering: Option<SteeringLimits>,
}

#[derive(Debug, Clone)]
pub struct TripLog {
    pub scenario: ScenarioKind,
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
    let mut world = World::new(sc.clone(), vp.clone(), setup.effects, setup.seed);
    let mut ctrl = MotionController::new(setup.controller, &vp.chassis());
    if let Some(limits) = setup.steering {
        ctrl = ctrl.with_steering_limits(limits);
    }
    ctrl.reset(0.0, 0.0);
    let perception = Perception {
        scenario: sc,
        vehicle: vp,
        planner: &setup.controller.planner,
        road: Some(setup.road),
    };
    let dt = ctrl.period_s();
    let steps = (sc.max_time_s / dt).ceil() as usize;
    let mut samples = Vec::with_capacity(steps);
    let mut hint = (0, 0);
    let mut end = TripEnd::Timeout;
    let mut solve_max = Duration::ZERO;
    // Where the car is at the end of one period is where the next starts:
    // projected once per period.
    let mut truth = world.truth();
    let mut last_steer = 0.0;
    for _ in 0..steps {
        let readings = world.sense(&truth);
        let seen = perception.observe(&readings, &ctrl, &mut hint);
        let cmd = ctrl.step(&seen.observation, &setup.matrix);
        solve_max = solve_max.max(cmd.mpc_solve_time);
        let steer = match setup.steering {
            Some(limits) => {
                let bounds = limits.at(seen.observation.speed_mps);
                bounds.limit(last_steer, cmd.steer, dt)
            }
            None => cmd.steer,
        };
        last_steer = steer;
        let actuators = Actuators {
            accel: cmd.accel,
            steer,
        };
        world.advance(actuators, dt);
        truth = world.truth();
        samples.push(world.sample(&truth, actuators, cmd.v_ref));
        if let Some(e) = world.outcome(&truth) {
            end = e;
            break;
        }
    }
    TripLog {
        scenario: sc.kind,
        weather: setup.weather,
        matrix: setup.matrix,
        period_s: dt,
        samples,
        end,
        mpc_failures: ctrl.mpc_failures(),
        mpc_solve_time_max: solve_max,
    }
}
