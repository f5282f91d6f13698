//! How much steering the car may be asked for at a speed. A road-wheel angle
//! δ at speed v gives, in a steady curve, the lateral acceleration
//! a = v² tan δ' / L with δ' = δ − K a (K the understeer gradient), so the
//! angle that keeps a within a limit is δ = atan(L a / v²) + K a, and the
//! angle rate that keeps the lateral jerk j within its limit is, to first
//! order, δ̇ = (L cos²δ' / v² + K) j (δ' = δ − K a, the angle's kinematic
//! part; cos² matters only at low speed). At low speed both grow past what the actuator
//! can do, and the actuator's own limits are the bound.
//!
//! The safety layer enforces these bounds on every frame; the MPC plans with
//! the same ones, so what it plans is what the car is allowed to do (planning
//! with the actuator's faster rate while the layer cut it made the lane change
//! oscillate: see README, "Safety layer").

use super::Chassis;

/// Lateral acceleration and jerk a steering command may cause.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LateralLimits {
    pub accel_mps2: f64,
    /// None: the angle rate is the actuator's at every speed.
    pub jerk_mps3: Option<f64>,
}

/// The angle and rate bounds at one speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteerBounds {
    /// Largest road-wheel angle either way, rad.
    pub angle_rad: f64,
    /// Largest road-wheel angle rate, rad/s.
    pub rate_rad_s: f64,
}

impl SteerBounds {
    /// `ask` within these bounds, `dt` s after the angle was `last`: the
    /// rate first, then the angle, so that where the speed has grown past
    /// what the last angle allows the angle limit wins (a lateral
    /// acceleration over the limit is the worse of the two).
    pub fn limit(&self, last: f64, ask: f64, dt: f64) -> f64 {
        ask.clamp(last - self.rate_rad_s * dt, last + self.rate_rad_s * dt)
            .clamp(-self.angle_rad, self.angle_rad)
    }
}

/// The steering bounds of one car: its actuator, and (where given) the
/// lateral limits through its geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteeringLimits {
    chassis: Chassis,
    lateral: Option<LateralLimits>,
}

impl SteeringLimits {
    /// Only the actuator's own angle and rate, at every speed.
    pub fn actuator(chassis: &Chassis) -> SteeringLimits {
        SteeringLimits {
            chassis: *chassis,
            lateral: None,
        }
    }

    /// The actuator's limits, narrowed with speed by the lateral limits.
    pub fn new(chassis: &Chassis, lateral: LateralLimits) -> SteeringLimits {
        SteeringLimits {
            chassis: *chassis,
            lateral: Some(lateral),
        }
    }

    /// The same car with other lateral limits (the engage transition's).
    pub fn with_lateral(&self, lateral: LateralLimits) -> SteeringLimits {
        SteeringLimits::new(&self.chassis, lateral)
    }

    /// The bounds at `speed` (m/s; its sign is ignored). They never widen
    /// as the speed grows.
    pub fn at(&self, speed: f64) -> SteerBounds {
        let actuator = SteerBounds {
            angle_rad: self.chassis.max_steer_rad,
            rate_rad_s: self.chassis.max_steer_rate,
        };
        let Some(lat) = self.lateral else {
            return actuator;
        };
        let v2 = speed * speed;
        if !v2.is_finite() || v2 < 1e-6 {
            return actuator;
        }
        let l = self.chassis.wheelbase_m;
        let k = self.chassis.understeer_gradient.max(0.0);
        let angle = (l * lat.accel_mps2 / v2).atan() + k * lat.accel_mps2;
        // da/dδ = v² / (L cos²δ' + K v²) grows with the angle (δ' its
        // kinematic part): the rate is the one of the largest angle allowed.
        let kinematic = angle.min(actuator.angle_rad) - k * lat.accel_mps2;
        let rate = lat.jerk_mps3.map_or(f64::INFINITY, |j| {
            (l * kinematic.cos().powi(2) / v2 + k) * j
        });
        SteerBounds {
            angle_rad: angle.min(actuator.angle_rad),
            rate_rad_s: rate.min(actuator.rate_rad_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A known answer, worked by hand, with an understeer gradient large
    /// enough that the rate's kinematic angle (δ − K a, not δ + K a or
    /// δ − K / a) shows: at 5 m/s with a = j = 3.59 and K = 0.01,
    /// δ = atan(2.79 · 3.59 / 25) + 0.0359 = 0.416961, δ′ = 0.381061, and
    /// the rate (2.79 cos²δ′ / 25 + 0.01) · 3.59 = 0.381129 rad/s (δ + K a
    /// would give 0.3598, δ − K / a 0.3717).
    #[test]
    fn the_rate_uses_the_kinematic_part_of_the_angle() {
        let c = Chassis {
            understeer_gradient: 0.01,
            ..rx450h()
        };
        let lat = LateralLimits {
            accel_mps2: 3.59,
            jerk_mps3: Some(3.59),
        };
        let b = SteeringLimits::new(&c, lat).at(5.0);
        assert!((b.angle_rad - 0.416961).abs() < 1e-6, "{b:?}");
        assert!((b.rate_rad_s - 0.381129).abs() < 1e-6, "{b:?}");
    }

    fn rx450h() -> Chassis {
        crate::sim::VehicleParams::shipped().unwrap().chassis()
    }

    #[test]
    fn the_actuator_bounds_low_speed_and_the_lateral_limits_high_speed() {
        let c = rx450h();
        let s = SteeringLimits::new(
            &c,
            LateralLimits {
                accel_mps2: 3.59,
                jerk_mps3: Some(3.59),
            },
        );
        let still = s.at(0.0);
        assert_eq!((still.angle_rad, still.rate_rad_s), (0.45, 0.4));
        // 50 km/h: (2.79 / 13.89² + 0.0019) × 3.59 ≈ 0.059 rad/s.
        let b50 = s.at(50.0 / 3.6);
        assert!((b50.rate_rad_s - 0.059).abs() < 0.003, "{b50:?}");
        // The steady-state lateral acceleration at the bound is the limit.
        let v = 25.0;
        let b = s.at(v);
        let a = v * v * (b.angle_rad - c.understeer_gradient * 3.59).tan() / c.wheelbase_m;
        assert!((a - 3.59).abs() < 1e-9, "{a}");
        assert_eq!(SteeringLimits::actuator(&c).at(40.0), still);
    }

    #[test]
    fn bounds_never_widen_with_speed() {
        let s = SteeringLimits::new(
            &rx450h(),
            LateralLimits {
                accel_mps2: 3.0,
                jerk_mps3: Some(5.0),
            },
        );
        let mut last = s.at(0.0);
        for i in 1..=400 {
            let b = s.at(i as f64 * 0.1);
            assert!(b.angle_rad <= last.angle_rad && b.rate_rad_s <= last.rate_rad_s);
            last = b;
        }
    }
}
