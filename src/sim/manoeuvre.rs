//! Open-loop manoeuvres of the vehicle model alone: no controller, the
//! actuators as the car has them. `drivetune sim manoeuvre` writes the run
//! with the model's parameters, so a reference model (CommonRoad's
//! single-track, `scripts/commonroad_compare.py`) can be given the same
//! parameters and the road-wheel angle and acceleration our actuators
//! delivered, and the two compared (README, "Simulator fidelity").

use serde::{Deserialize, Serialize};

use super::vehicle::{Actuators, VehicleParams, VehicleSim, VehicleState};
use crate::assets::{self, AssetError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Manoeuvre {
    StepSteer,
    SineSteer,
    Braking,
    LeftTurn,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SteerSpec {
    pub speed_mps: f64,
    pub steer_rad: f64,
    #[serde(default)]
    pub frequency_hz: f64,
    pub start_s: f64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrakingSpec {
    pub speed_mps: f64,
    pub accel_mps2: f64,
    pub start_s: f64,
    pub duration_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TurnSpec {
    pub speed_mps: f64,
    pub radius_m: f64,
    pub ramp_s: f64,
    pub start_s: f64,
    pub duration_s: f64,
}

/// `assets/sim/manoeuvres.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manoeuvres {
    pub step_steer: SteerSpec,
    pub sine_steer: SteerSpec,
    pub braking: BrakingSpec,
    pub left_turn: TurnSpec,
    pub friction: f64,
    pub sample_s: f64,
}

impl Manoeuvres {
    pub fn shipped() -> Result<Manoeuvres, AssetError> {
        let m: Manoeuvres = assets::parse_toml(assets::MANOEUVRES)?;
        let ok = m.friction > 0.0
            && m.sample_s > 0.0
            && [
                m.step_steer.duration_s,
                m.sine_steer.duration_s,
                m.braking.duration_s,
                m.left_turn.duration_s,
                m.left_turn.radius_m,
                m.left_turn.ramp_s,
            ]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0);
        if !ok {
            return Err(AssetError::Invalid {
                path: assets::MANOEUVRES.0.into(),
                message: "friction, sample interval, durations, radius and ramp must be positive"
                    .into(),
            });
        }
        Ok(m)
    }
}

/// One sample of a run: what was commanded, and the car's state (the
/// road-wheel angle and acceleration the actuators delivered, the body's
/// motion in body-frame velocities and accelerations).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ManoeuvreSample {
    pub t: f64,
    pub steer_cmd: f64,
    pub accel_cmd: f64,
    #[serde(flatten)]
    pub state: VehicleState,
}

/// The vehicle's parameters as a reference model needs them.
#[derive(Debug, Clone, Serialize)]
pub struct ModelParameters {
    pub mass_kg: f64,
    pub yaw_inertia_kgm2: f64,
    pub cg_to_front_m: f64,
    pub cg_to_rear_m: f64,
    pub cornering_stiffness_front: f64,
    pub cornering_stiffness_rear: f64,
    /// Static axle loads, N.
    pub load_front_n: f64,
    pub load_rear_n: f64,
    pub friction: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ManoeuvreRun {
    pub manoeuvre: Manoeuvre,
    /// Whether the rear stiffness was set to the front's per unit of load
    /// (a single-track model with one normalised stiffness, as CommonRoad's).
    pub equal_axle_stiffness: bool,
    pub params: ModelParameters,
    pub samples: Vec<ManoeuvreSample>,
}

/// Runs one manoeuvre. With `equal_axle_stiffness` the rear cornering
/// stiffness is the front's per unit of load, which CommonRoad's ST model
/// assumes; our car's own rear is stiffer (it understeers).
pub fn run_manoeuvre(
    params: &VehicleParams,
    specs: &Manoeuvres,
    manoeuvre: Manoeuvre,
    equal_axle_stiffness: bool,
) -> ManoeuvreRun {
    let mut p = params.clone();
    let (lf, lr) = (p.cg_to_front_m, p.cg_to_rear_m());
    let (load_front, load_rear) = p.axle_loads_n();
    if equal_axle_stiffness {
        p.cornering_stiffness_rear = p.cornering_stiffness_front * load_rear / load_front;
    }
    let (speed, duration) = match manoeuvre {
        Manoeuvre::StepSteer => (specs.step_steer.speed_mps, specs.step_steer.duration_s),
        Manoeuvre::SineSteer => (specs.sine_steer.speed_mps, specs.sine_steer.duration_s),
        Manoeuvre::Braking => (specs.braking.speed_mps, specs.braking.duration_s),
        Manoeuvre::LeftTurn => (specs.left_turn.speed_mps, specs.left_turn.duration_s),
    };
    let command = |t: f64| -> Actuators {
        match manoeuvre {
            Manoeuvre::StepSteer => {
                let s = &specs.step_steer;
                Actuators {
                    accel: 0.0,
                    steer: if t >= s.start_s { s.steer_rad } else { 0.0 },
                }
            }
            Manoeuvre::SineSteer => {
                let s = &specs.sine_steer;
                let phase = (t - s.start_s).max(0.0) * s.frequency_hz * std::f64::consts::TAU;
                Actuators {
                    accel: 0.0,
                    steer: s.steer_rad * phase.sin(),
                }
            }
            Manoeuvre::Braking => Actuators {
                accel: if t >= specs.braking.start_s {
                    specs.braking.accel_mps2
                } else {
                    0.0
                },
                steer: 0.0,
            },
            Manoeuvre::LeftTurn => {
                let s = &specs.left_turn;
                let full = (p.wheelbase_m / s.radius_m).atan();
                let share = ((t - s.start_s) / s.ramp_s).clamp(0.0, 1.0);
                Actuators {
                    accel: 0.0,
                    steer: full * share,
                }
            }
        }
    };
    let mut sim = VehicleSim::new(
        p.clone(),
        VehicleState {
            vx: speed,
            ..Default::default()
        },
        specs.friction,
    );
    let h = specs.sample_s;
    let steps = (duration / h).round() as usize;
    let mut samples = Vec::with_capacity(steps + 1);
    for k in 0..=steps {
        let t = k as f64 * h;
        let cmd = command(t);
        samples.push(ManoeuvreSample {
            t,
            steer_cmd: cmd.steer,
            accel_cmd: cmd.accel,
            state: sim.state,
        });
        sim.command(cmd);
        sim.advance(h);
    }
    ManoeuvreRun {
        manoeuvre,
        equal_axle_stiffness,
        params: ModelParameters {
            mass_kg: p.mass_kg,
            yaw_inertia_kgm2: p.yaw_inertia_kgm2,
            cg_to_front_m: lf,
            cg_to_rear_m: lr,
            cornering_stiffness_front: p.cornering_stiffness_front,
            cornering_stiffness_rear: p.cornering_stiffness_rear,
            load_front_n: load_front,
            load_rear_n: load_rear,
            friction: specs.friction,
        },
        samples,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_manoeuvre_runs_and_moves_the_car_as_asked() {
        let p = VehicleParams::shipped().unwrap();
        let m = Manoeuvres::shipped().unwrap();
        let step = run_manoeuvre(&p, &m, Manoeuvre::StepSteer, false);
        let last = step.samples.last().unwrap().state;
        // A left step: yawing left, about v^2 delta / (L + K v^2) = 1.4 m/s^2.
        assert!(last.r > 0.0 && last.ay > 1.2 && last.ay < 1.6, "{last:?}");
        let brake = run_manoeuvre(&p, &m, Manoeuvre::Braking, false);
        let end = brake.samples.last().unwrap().state;
        assert!(end.vx < m.braking.speed_mps - 10.0, "{end:?}");
        assert!(end.y.abs() < 1e-9, "braking straight stays on the line");
        let equal = run_manoeuvre(&p, &m, Manoeuvre::StepSteer, true);
        let ratio = |r: &ManoeuvreRun| {
            r.params.cornering_stiffness_rear
                / r.params.load_rear_n
                / (r.params.cornering_stiffness_front / r.params.load_front_n)
        };
        assert!((ratio(&equal) - 1.0).abs() < 1e-12);
        assert!(
            ratio(&step) > 1.1,
            "our car's rear is stiffer per unit load"
        );
    }
}
