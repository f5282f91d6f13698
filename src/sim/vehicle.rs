//! Dynamic bicycle model of the paper's car with tyre forces that saturate at
//! μ·Fz (friction circle shared with the longitudinal force), a kinematic
//! model blended in at low speed, and drive-by-wire actuators with pure delay
//! and first-order lag.

use std::collections::VecDeque;

use serde::Deserialize;

use crate::assets::{self, AssetError};

const G: f64 = 9.81;

#[derive(Debug, Clone, Deserialize)]
pub struct VehicleParams {
    pub name: String,
    pub mass_kg: f64,
    pub wheelbase_m: f64,
    pub cg_to_front_m: f64,
    pub width_m: f64,
    pub length_m: f64,
    pub yaw_inertia_kgm2: f64,
    pub cornering_stiffness_front: f64,
    pub cornering_stiffness_rear: f64,
    pub max_steer_rad: f64,
    pub max_steer_rate_rad_s: f64,
    pub steering_ratio: f64,
    pub steer_lag_s: f64,
    pub steer_delay_s: f64,
    pub accel_lag_s: f64,
    pub accel_delay_s: f64,
    pub blend_low_mps: f64,
    pub blend_high_mps: f64,
    pub overlap_clearance_m: f64,
    pub side_margin_m: f64,
}

impl VehicleParams {
    pub fn shipped() -> Result<VehicleParams, AssetError> {
        let p: VehicleParams = assets::parse_toml(assets::VEHICLE)?;
        let positive = [
            p.mass_kg,
            p.wheelbase_m,
            p.cg_to_front_m,
            p.yaw_inertia_kgm2,
            p.cornering_stiffness_front,
            p.cornering_stiffness_rear,
            p.max_steer_rad,
            p.max_steer_rate_rad_s,
            p.steer_lag_s,
            p.accel_lag_s,
        ];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0))
            || p.cg_to_front_m >= p.wheelbase_m
            || p.blend_low_mps >= p.blend_high_mps
        {
            return Err(AssetError::Invalid {
                path: assets::VEHICLE.0.into(),
                message: "masses, lengths, stiffnesses and lags must be positive; cg inside the wheelbase; blend_low < blend_high".into(),
            });
        }
        Ok(p)
    }

    /// Static loads on the front and rear axle, N (no load transfer).
    pub(crate) fn axle_loads_n(&self) -> (f64, f64) {
        let weight = self.mass_kg * G;
        (
            weight * self.cg_to_rear_m() / self.wheelbase_m,
            weight * self.cg_to_front_m / self.wheelbase_m,
        )
    }

    pub(crate) fn cg_to_rear_m(&self) -> f64 {
        self.wheelbase_m - self.cg_to_front_m
    }

    /// Two cars whose centres are closer than this across the road overlap.
    pub(crate) fn overlap_width_m(&self) -> f64 {
        self.width_m + self.overlap_clearance_m
    }

    /// What the controllers are told of this car. The understeer gradient of
    /// the linear bicycle model, K = m/L (lr/Cf − lf/Cr) with per-axle
    /// cornering stiffnesses (0.0019 rad/(m/s²) for the RX450h: 0.006 rad more
    /// road-wheel angle than L κ in the 23.89 m curve at 30 km/h).
    pub fn chassis(&self) -> crate::control::Chassis {
        let (lf, lr) = (self.cg_to_front_m, self.cg_to_rear_m());
        crate::control::Chassis {
            wheelbase_m: self.wheelbase_m,
            understeer_gradient: self.mass_kg / self.wheelbase_m
                * (lr / self.cornering_stiffness_front - lf / self.cornering_stiffness_rear),
            max_steer_rad: self.max_steer_rad,
            max_steer_rate: self.max_steer_rate_rad_s,
        }
    }
}

/// Ground truth of the simulated car.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VehicleState {
    pub x: f64,
    pub y: f64,
    pub psi: f64,
    /// Body-frame longitudinal and lateral velocity, m/s.
    pub vx: f64,
    pub vy: f64,
    /// Yaw rate, rad/s.
    pub r: f64,
    /// Road-wheel angle, rad.
    pub steer: f64,
    /// Longitudinal acceleration delivered by the powertrain/brakes, m/s^2.
    pub accel: f64,
    /// Body-frame accelerations an IMU would measure, m/s^2.
    pub ax: f64,
    pub ay: f64,
}

/// Commands as the drive-by-wire system receives them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Actuators {
    pub accel: f64,
    pub steer: f64,
}

#[derive(Debug, Clone)]
pub(crate) struct VehicleSim {
    pub params: VehicleParams,
    pub state: VehicleState,
    friction: f64,
    time: f64,
    pending: VecDeque<(f64, Actuators)>,
    applied: Actuators,
}

impl VehicleSim {
    pub fn new(params: VehicleParams, initial: VehicleState, friction: f64) -> VehicleSim {
        VehicleSim {
            params,
            state: initial,
            friction,
            time: 0.0,
            pending: VecDeque::new(),
            applied: Actuators {
                accel: 0.0,
                steer: initial.steer,
            },
        }
    }

    /// Hands a command to the drive-by-wire system; it takes effect after the
    /// actuator delays.
    pub fn command(&mut self, cmd: Actuators) {
        self.pending.push_back((self.time, cmd));
    }

    /// Advances the simulation by `dt` in sub-steps of at most 2 ms.
    pub(crate) fn advance(&mut self, dt: f64) {
        let n = (dt / 0.002).ceil().max(1.0) as usize;
        let h = dt / n as f64;
        for _ in 0..n {
            self.release_delayed();
            self.substep(h);
            self.time += h;
        }
    }

    fn release_delayed(&mut self) {
        let p = &self.params;
        // Accel and steering have their own delays: each takes the newest command
        // that is old enough for it.
        for &(t, cmd) in self.pending.iter() {
            if self.time - t >= p.accel_delay_s - 1e-12 {
                self.applied.accel = cmd.accel;
            }
            if self.time - t >= p.steer_delay_s - 1e-12 {
                self.applied.steer = cmd.steer;
            }
        }
        let keep_after = self.time - p.accel_delay_s.max(p.steer_delay_s);
        while self.pending.len() > 1 && self.pending[1].0 <= keep_after {
            self.pending.pop_front();
        }
    }

    fn substep(&mut self, h: f64) {
        let p = &self.params;
        let s = &mut self.state;
        let mu = self.friction;
        let (lf, lr) = (p.cg_to_front_m, p.cg_to_rear_m());
        let l = p.wheelbase_m;

        // Actuators: steering rate-limited first-order lag; acceleration lag.
        let steer_target = self.applied.steer.clamp(-p.max_steer_rad, p.max_steer_rad);
        let steer_rate = ((steer_target - s.steer) / p.steer_lag_s)
            .clamp(-p.max_steer_rate_rad_s, p.max_steer_rate_rad_s);
        s.steer += steer_rate * h;
        s.accel += (self.applied.accel - s.accel) * h / p.accel_lag_s;
        // Tyres cannot deliver more longitudinal force than friction allows.
        let a_long = s.accel.clamp(-mu * G, mu * G);

        // Dynamic bicycle with friction-circle-limited lateral forces.
        let (fzf, fzr) = p.axle_loads_n();
        let long_use = (a_long / (mu * G)).clamp(-0.99, 0.99);
        let lat_share = (1.0 - long_use * long_use).sqrt();
        let vx = s.vx.max(0.1);
        let alpha_f = (s.vy + lf * s.r).atan2(vx) - s.steer;
        let alpha_r = (s.vy - lr * s.r).atan2(vx);
        let tyre = |c: f64, alpha: f64, fz: f64| {
            let fmax = mu * fz * lat_share;
            -fmax * (c * alpha / fmax).tanh()
        };
        let fyf = tyre(p.cornering_stiffness_front, alpha_f, fzf);
        let fyr = tyre(p.cornering_stiffness_rear, alpha_r, fzr);
        let dvy_dyn = (fyf * s.steer.cos() + fyr) / p.mass_kg - s.r * s.vx;
        let dr_dyn = (lf * fyf * s.steer.cos() - lr * fyr) / p.yaw_inertia_kgm2;
        // The front tyre's lateral force, turned with the wheel, has a component
        // against the motion (cornering resistance): without it a car coasting
        // through a curve gained speed (8.33 -> 9.11 m/s in 8 s on the paper's
        // left turn), found against CommonRoad's model (tests/small/commonroad.rs).
        let dvx = a_long - fyf * s.steer.sin() / p.mass_kg + s.r * s.vy;

        // Kinematic model: slip angle β = atan(lr tanδ / L), yaw rate v cosβ tanδ / L.
        let beta = (lr * s.steer.tan() / l).atan();
        let v = s.vx;
        let vy_kin = v * beta.tan();
        let r_kin = v * beta.cos() * s.steer.tan() / l;

        let w = ((s.vx - p.blend_low_mps) / (p.blend_high_mps - p.blend_low_mps)).clamp(0.0, 1.0);
        let vx_new = (s.vx + dvx * h).max(0.0);
        let (vy_new, r_new) = if w <= 0.0 {
            (vy_kin, r_kin)
        } else {
            let vy_d = s.vy + dvy_dyn * h;
            let r_d = s.r + dr_dyn * h;
            (w * vy_d + (1.0 - w) * vy_kin, w * r_d + (1.0 - w) * r_kin)
        };
        s.ax = (vx_new - s.vx) / h - s.r * s.vy;
        s.ay = (vy_new - s.vy) / h + s.r * s.vx;
        s.vx = vx_new;
        s.vy = vy_new;
        s.r = r_new;
        if s.vx <= 0.0 {
            // A stopped car does not slide sideways or yaw.
            s.vx = 0.0;
            s.vy = 0.0;
            s.r = 0.0;
            s.accel = s.accel.max(0.0).min(self.applied.accel.max(0.0));
        }
        let (sin, cos) = s.psi.sin_cos();
        s.x += (s.vx * cos - s.vy * sin) * h;
        s.y += (s.vx * sin + s.vy * cos) * h;
        s.psi += s.r * h;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim(mu: f64, vx: f64) -> VehicleSim {
        VehicleSim::new(
            VehicleParams::shipped().unwrap(),
            VehicleState {
                vx,
                ..Default::default()
            },
            mu,
        )
    }

    #[test]
    fn accelerates_as_commanded_after_delay_and_lag() {
        let mut s = sim(0.9, 0.0);
        s.command(Actuators {
            accel: 2.0,
            steer: 0.0,
        });
        s.advance(0.05);
        assert_eq!(s.state.vx, 0.0, "nothing before the 0.1 s delay");
        s.advance(5.0);
        assert!((s.state.accel - 2.0).abs() < 0.01);
        // ~ 2 m/s^2 for ~4.6 s of effective time
        assert!(s.state.vx > 8.5 && s.state.vx < 9.5, "{}", s.state.vx);
    }

    #[test]
    fn coasting_through_a_curve_loses_speed_to_cornering_resistance() {
        // No drive force: the front tyre's lateral force, turned with the
        // wheel, slows the car; it must never speed it up.
        let mut s = sim(0.9, 8.33);
        s.command(Actuators {
            accel: 0.0,
            steer: (2.79f64 / 23.89).atan(),
        });
        s.advance(8.0);
        let v = s.state.vx.hypot(s.state.vy);
        assert!(v < 8.33 && v > 7.5, "{v}");
    }

    #[test]
    fn steady_cornering_matches_the_bicycle_model() {
        // At 8.33 m/s with the steering for R = 23.89 m, the car circles with
        // lateral acceleration ≈ v²/R (understeer shifts it a little).
        let mut s = sim(0.9, 8.33);
        let delta = (2.79f64 / 23.89).atan();
        s.command(Actuators {
            accel: 0.0,
            steer: delta,
        });
        s.advance(6.0);
        let ay_expected = 8.33f64.powi(2) / 23.89;
        assert!(
            (s.state.ay - ay_expected).abs() / ay_expected < 0.15,
            "{} vs {ay_expected}",
            s.state.ay
        );
        assert!(s.state.r > 0.0);
    }

    #[test]
    fn the_understeer_gradient_predicts_the_steering_a_curve_needs() {
        let p = VehicleParams::shipped().unwrap();
        let chassis = p.chassis();
        assert!(
            (chassis.understeer_gradient - 0.00192).abs() < 0.0001,
            "{}",
            chassis.understeer_gradient
        );
        let kappa = 1.0 / 23.89;
        let curvature_driven = |delta: f64| {
            let mut s = sim(0.9, 8.33);
            s.command(Actuators {
                accel: 0.0,
                steer: delta,
            });
            s.advance(6.0);
            s.state.r / s.state.vx
        };
        let with_understeer = curvature_driven((chassis.effective_wheelbase(8.33) * kappa).atan());
        let kinematic = curvature_driven((p.wheelbase_m * kappa).atan());
        let miss = |c: f64| (c - kappa).abs() / kappa;
        assert!(miss(with_understeer) < 0.02, "{with_understeer} vs {kappa}");
        assert!(
            miss(kinematic) > 2.0 * miss(with_understeer),
            "{kinematic} vs {with_understeer}"
        );
    }

    #[test]
    fn low_friction_saturates_lateral_force() {
        let run = |mu| {
            let mut s = sim(mu, 15.0);
            s.command(Actuators {
                accel: 0.0,
                steer: 0.2,
            });
            s.advance(3.0);
            s.state.ay
        };
        let (dry, snow) = (run(0.9), run(0.3));
        assert!(snow <= 0.3 * G * 1.02, "snow ay {snow}");
        assert!(dry > snow * 2.0, "dry {dry} snow {snow}");
    }

    #[test]
    fn brakes_to_a_stop_and_stays() {
        let mut s = sim(0.9, 5.0);
        s.command(Actuators {
            accel: -3.0,
            steer: 0.0,
        });
        s.advance(5.0);
        assert_eq!(s.state.vx, 0.0);
        let x = s.state.x;
        s.advance(1.0);
        assert_eq!(s.state.x, x);
    }
}
