//! Like openpilot's panda safety: one small module that knows the limits
//! (acceleration, its rate, steering angle and rate), the rolling counter and
//! the checksum, and nothing else. Planners and models cannot reach around it:
//! command frames are only built here.

use serde::Deserialize;
use thiserror::Error;

use crate::assets::{self, AssetError};
use crate::can::{CanFrame, Dbc, DbcError, encode_counted};
use crate::control::Chassis;

#[derive(Debug, Clone, Deserialize)]
pub struct SafetyLimits {
    pub accel_min: f64,
    pub accel_max: f64,
    pub accel_rate_max: f64,
    pub steer_max: f64,
    pub steer_rate_max: f64,
    /// Lateral acceleration the steering may ask for at any speed, m/s².
    pub lateral_accel_max: f64,
    /// Wrong counters on one message that revoke control.
    pub wrong_counter_budget: u32,
    /// Driver torque that counts as steering (an override), Nm.
    pub driver_torque_override_nm: f64,
    /// How long a trip waits for the vehicle to be ready, s.
    pub ready_wait_s: f64,
}

impl SafetyLimits {
    pub fn shipped() -> Result<SafetyLimits, AssetError> {
        let l: SafetyLimits = assets::parse_toml(assets::SAFETY)?;
        let ok = l.accel_min < 0.0
            && l.accel_max > 0.0
            && l.accel_rate_max > 0.0
            && l.steer_max > 0.0
            && l.steer_rate_max > 0.0
            && l.lateral_accel_max > 0.0
            && l.wrong_counter_budget > 0
            && l.driver_torque_override_nm > 0.0
            && l.ready_wait_s > 0.0;
        if !ok {
            return Err(AssetError::Invalid {
                path: assets::SAFETY.0.into(),
                message: "limits must be positive (accel_min negative)".into(),
            });
        }
        Ok(l)
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum SafetyError {
    #[error("the vehicle does not report ready: engaging is refused")]
    NotReady,
    #[error("not engaged: no commands are sent")]
    NotEngaged,
    #[error("the action matrix in force violated the safety envelope: commands are refused")]
    EnvelopeViolated,
    #[error("command {0} is not a finite number")]
    NonFinite(&'static str),
    #[error("DBC error: {0}")]
    Dbc(String),
}

impl From<DbcError> for SafetyError {
    fn from(e: DbcError) -> Self {
        SafetyError::Dbc(e.to_string())
    }
}

pub struct SafetyLayer {
    dbc: Dbc,
    limits: SafetyLimits,
    chassis: Chassis,
    counter: u8,
    ready: bool,
    engaged: bool,
    last_accel: f64,
    last_steer: f64,
}

impl SafetyLayer {
    /// The layer for a car of this geometry (the speed-dependent steering
    /// limits go through its wheelbase and understeer gradient).
    pub fn new(dbc: Dbc, limits: SafetyLimits, chassis: Chassis) -> SafetyLayer {
        SafetyLayer {
            dbc,
            limits,
            chassis,
            counter: 0,
            ready: false,
            engaged: false,
            last_accel: 0.0,
            last_steer: 0.0,
        }
    }

    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// The road-wheel angle and rate allowed at `speed` (m/s): the angle
    /// whose steady-state lateral acceleration stays within the limit,
    /// δ = atan(L a / v²) + K a (the kinematic curvature plus the
    /// understeer), and never more than the actuator's own angle; the rate is
    /// the actuator's at every speed (see README, "Safety layer").
    pub fn steer_limits_at(&self, speed: f64) -> (f64, f64) {
        let l = &self.limits;
        let v2 = speed * speed;
        if v2 < 1e-6 {
            return (l.steer_max, l.steer_rate_max);
        }
        let k = self.chassis.understeer_gradient.max(0.0);
        let a = l.lateral_accel_max;
        let angle = (self.chassis.wheelbase_m * a / v2).atan() + k * a;
        (angle.min(l.steer_max), l.steer_rate_max)
    }

    /// The acceleration last commanded (after the limits), m/s^2.
    pub(crate) fn last_accel(&self) -> f64 {
        self.last_accel
    }

    pub fn engaged(&self) -> bool {
        self.engaged
    }

    /// Feedback from the DBW node: whether it is ready to be engaged, and the
    /// steering angle it has now (the start of the rate limit).
    pub fn on_status(&mut self, ready: bool, steer_now: f64) {
        self.ready = ready;
        if !ready {
            self.engaged = false;
        }
        if !self.engaged && steer_now.is_finite() {
            self.last_steer = steer_now;
        }
    }

    fn frame(&mut self, name: &str, values: &[(&str, f64)]) -> Result<CanFrame, SafetyError> {
        Ok(encode_counted(&self.dbc, name, values, self.counter)?)
    }

    /// Asks the DBW node to engage; refused unless it reports ready.
    pub fn engage(&mut self) -> Result<CanFrame, SafetyError> {
        if !self.ready {
            return Err(SafetyError::NotReady);
        }
        self.engaged = true;
        self.last_accel = 0.0;
        let f = self.frame("DBW_ENABLE", &[("ENABLE_REQ", 1.0)])?;
        self.counter = (self.counter + 1) % 16;
        Ok(f)
    }

    /// While not engaged the controller still says it is alive (ENABLE_REQ and
    /// DISABLE_REQ both 0), so the DBW node and a UDP peer learn of it.
    pub(crate) fn heartbeat(&mut self) -> Result<CanFrame, SafetyError> {
        let f = self.frame("DBW_ENABLE", &[])?;
        self.counter = (self.counter + 1) % 16;
        Ok(f)
    }

    /// Disengages (takeover, fault, stop): always allowed.
    pub fn disengage(&mut self) -> Result<CanFrame, SafetyError> {
        self.engaged = false;
        let f = self.frame("DBW_ENABLE", &[("DISABLE_REQ", 1.0)])?;
        self.counter = (self.counter + 1) % 16;
        Ok(f)
    }

    /// The command frames for one control period: acceleration (or brake) and
    /// steering, limited in value and rate. `envelope_ok` is false when the
    /// matrix in force failed the envelope: nothing is sent then.
    pub fn commands(
        &mut self,
        accel: f64,
        steer: f64,
        speed: f64,
        dt: f64,
        envelope_ok: bool,
    ) -> Result<Vec<CanFrame>, SafetyError> {
        if !self.engaged {
            return Err(SafetyError::NotEngaged);
        }
        if !envelope_ok {
            return Err(SafetyError::EnvelopeViolated);
        }
        if !accel.is_finite() {
            return Err(SafetyError::NonFinite("acceleration"));
        }
        if !steer.is_finite() {
            return Err(SafetyError::NonFinite("steering"));
        }
        if !speed.is_finite() {
            return Err(SafetyError::NonFinite("speed"));
        }
        let l = self.limits.clone();
        let dt = dt.clamp(1e-3, 1.0);
        let a = accel.clamp(l.accel_min, l.accel_max).clamp(
            self.last_accel - l.accel_rate_max * dt,
            self.last_accel + l.accel_rate_max * dt,
        );
        // The rate first, then the angle: where the speed has grown past
        // what the last angle allows, the angle limit wins (a lateral
        // acceleration over the limit is the worse of the two).
        let (steer_max, steer_rate) = self.steer_limits_at(speed);
        let s = steer
            .clamp(
                self.last_steer - steer_rate * dt,
                self.last_steer + steer_rate * dt,
            )
            .clamp(-steer_max, steer_max);
        self.last_accel = a;
        self.last_steer = s;
        let (throttle, brake) = if a >= 0.0 { (a, 0.0) } else { (0.0, -a) };
        let frames = vec![
            self.frame(
                "ACCEL_CMD",
                &[("ACCEL_CMD", throttle), ("ACCEL_ENABLE", 1.0)],
            )?,
            self.frame(
                "BRAKE_CMD",
                &[("BRAKE_DECEL_CMD", brake), ("BRAKE_ENABLE", 1.0)],
            )?,
            self.frame(
                "STEER_CMD",
                &[
                    ("STEER_ANGLE_CMD", s),
                    ("STEER_RATE_LIMIT", l.steer_rate_max),
                    ("STEER_ENABLE", 1.0),
                ],
            )?,
        ];
        self.counter = (self.counter + 1) % 16;
        Ok(frames)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::can::{FrameCheck, FrameFault, RxChecker};

    fn layer() -> SafetyLayer {
        SafetyLayer::new(
            Dbc::shipped().unwrap(),
            SafetyLimits::shipped().unwrap(),
            crate::sim::VehicleParams::shipped().unwrap().chassis(),
        )
    }

    fn decoded(f: &CanFrame) -> BTreeMap<String, f64> {
        Dbc::shipped().unwrap().decode(f).unwrap().1
    }

    #[test]
    fn engages_only_when_ready() {
        let mut s = layer();
        assert_eq!(s.engage().unwrap_err(), SafetyError::NotReady);
        assert_eq!(
            s.commands(1.0, 0.0, 0.0, 0.02, true).unwrap_err(),
            SafetyError::NotEngaged
        );
        s.on_status(true, 0.0);
        let f = s.engage().unwrap();
        assert_eq!(decoded(&f)["ENABLE_REQ"], 1.0);
        assert!(s.engaged());
        s.on_status(false, 0.0);
        assert!(!s.engaged(), "losing ready disengages");
    }

    #[test]
    fn limits_value_and_rate_of_every_command() {
        let mut s = layer();
        s.on_status(true, 0.0);
        s.engage().unwrap();
        // A wild request: 50 m/s^2 and 2 rad of steering in one 20 ms period.
        let frames = s.commands(50.0, 2.0, 0.0, 0.02, true).unwrap();
        let a = decoded(&frames[0])["ACCEL_CMD"];
        let st = decoded(&frames[2])["STEER_ANGLE_CMD"];
        assert!(
            (a - 0.2).abs() < 1e-3,
            "accel rate-limited to 10 m/s^3 * 0.02 s: {a}"
        );
        assert!(
            (st - 0.008).abs() < 1e-3,
            "steer rate-limited to 0.4 rad/s * 0.02 s: {st}"
        );
        for _ in 0..500 {
            s.commands(50.0, 2.0, 0.0, 0.02, true).unwrap();
        }
        let frames = s.commands(50.0, 2.0, 0.0, 0.02, true).unwrap();
        assert!((decoded(&frames[0])["ACCEL_CMD"] - 3.0).abs() < 1e-3);
        assert!((decoded(&frames[2])["STEER_ANGLE_CMD"] - 0.45).abs() < 1e-3);
        // Braking goes out as a positive deceleration on BRAKE_CMD.
        for _ in 0..500 {
            s.commands(-9.0, 0.0, 0.0, 0.02, true).unwrap();
        }
        let frames = s.commands(-9.0, 0.0, 0.0, 0.02, true).unwrap();
        assert_eq!(decoded(&frames[0])["ACCEL_CMD"], 0.0);
        assert!((decoded(&frames[1])["BRAKE_DECEL_CMD"] - 5.0).abs() < 1e-3);
    }

    #[test]
    fn refuses_non_finite_and_envelope_violations() {
        let mut s = layer();
        s.on_status(true, 0.0);
        s.engage().unwrap();
        assert_eq!(
            s.commands(f64::NAN, 0.0, 0.0, 0.02, true).unwrap_err(),
            SafetyError::NonFinite("acceleration")
        );
        assert_eq!(
            s.commands(0.0, f64::INFINITY, 0.0, 0.02, true).unwrap_err(),
            SafetyError::NonFinite("steering")
        );
        assert_eq!(
            s.commands(0.0, 0.0, 0.0, 0.02, false).unwrap_err(),
            SafetyError::EnvelopeViolated
        );
    }

    #[test]
    fn counter_rolls_and_checksums_verify() {
        let mut s = layer();
        s.on_status(true, 0.0);
        s.engage().unwrap();
        let mut rx = RxChecker::new(Dbc::shipped().unwrap());
        let mut counters = vec![];
        for _ in 0..20 {
            let frames = s.commands(0.5, 0.01, 0.0, 0.02, true).unwrap();
            counters.push(decoded(&frames[2])["COUNTER"] as u8);
            for f in &frames {
                assert!(matches!(rx.check(f), FrameCheck::Accepted(_)), "{f:?}");
            }
        }
        assert_eq!(counters[..3], [1, 2, 3]);
        assert!(counters.contains(&0), "wraps at 16");
        assert!(rx.faults.is_empty());
    }

    #[test]
    fn bad_frames_are_dropped_and_counted() {
        let mut s = layer();
        s.on_status(true, 0.0);
        s.engage().unwrap();
        let mut rx = RxChecker::new(Dbc::shipped().unwrap());
        let good = s.commands(0.5, 0.0, 0.0, 0.02, true).unwrap().remove(0);
        assert!(matches!(rx.check(&good), FrameCheck::Accepted(_)));
        // The same frame again: its counter did not move.
        assert_eq!(
            rx.check(&good),
            FrameCheck::Dropped(FrameFault::StaleCounter)
        );
        let mut corrupt = s.commands(0.5, 0.0, 0.0, 0.02, true).unwrap().remove(0);
        corrupt.data[0] ^= 0x01;
        assert_eq!(
            rx.check(&corrupt),
            FrameCheck::Dropped(FrameFault::BadChecksum)
        );
        let short = CanFrame {
            id: good.id,
            extended: false,
            data: vec![0; 3],
        };
        assert_eq!(
            rx.check(&short),
            FrameCheck::Dropped(FrameFault::WrongLength)
        );
        let unknown = CanFrame {
            id: 0x7AB,
            extended: false,
            data: vec![0; 8],
        };
        assert_eq!(
            rx.check(&unknown),
            FrameCheck::Dropped(FrameFault::UnknownId)
        );
        assert_eq!(rx.faults.values().sum::<u64>(), 4);
    }

    #[test]
    fn steering_narrows_with_speed_to_the_lateral_limits() {
        let s = layer();
        let (a0, r0) = s.steer_limits_at(0.0);
        assert_eq!(
            (a0, r0),
            (0.45, 0.4),
            "at a standstill the actuator's own limits"
        );
        // The paper's left turn: 30 km/h in a 23.89 m curve needs about
        // 0.12 rad (2.9 m/s^2); the limit leaves room for it.
        let (a30, _) = s.steer_limits_at(30.0 / 3.6);
        assert!(a30 > 0.13 && a30 < 0.16, "{a30}");
        // At 100 km/h: 3.59 m/s^2 is about 0.02 rad of road-wheel angle.
        let (a100, r100) = s.steer_limits_at(100.0 / 3.6);
        assert!(a100 < 0.021, "{a100}");
        assert_eq!(r100, 0.4, "the rate stays the actuator's");
        let mut last = (f64::INFINITY, f64::INFINITY);
        for v in 0..=40 {
            let (a, r) = s.steer_limits_at(v as f64);
            assert!(
                a <= last.0 && r <= last.1,
                "limits never widen with speed ({v} m/s)"
            );
            last = (a, r);
        }
    }

    proptest::proptest! {
        /// Whatever is asked, at any speed: every frame's command lies inside
        /// the speed's limits, and moves by no more than the rate limits allow
        /// (plus what the angle limit itself moved as the speed changed).
        #[test]
        fn no_frame_leaves_the_speed_dependent_envelope(
            asks in proptest::collection::vec((-50.0f64..50.0, -3.0f64..3.0, -0.3f64..0.3), 1..200),
            v0 in 0.0f64..40.0,
        ) {
            let mut s = layer();
            s.on_status(true, 0.0);
            s.engage().unwrap();
            let l = s.limits().clone();
            let dbc = Dbc::shipped().unwrap();
            let decoded = |f: &CanFrame| dbc.decode(f).unwrap().1;
            let dt = 0.02;
            let (mut v, mut last_a, mut last_s) = (v0, 0.0, 0.0);
            let mut last_max = s.steer_limits_at(v).0;
            for (accel, steer, dv) in asks {
                v = (v + dv).clamp(0.0, 40.0);
                let frames = s.commands(accel, steer, v, dt, true).unwrap();
                let a = decoded(&frames[0])["ACCEL_CMD"] - decoded(&frames[1])["BRAKE_DECEL_CMD"];
                let st = decoded(&frames[2])["STEER_ANGLE_CMD"];
                let (max, rate) = s.steer_limits_at(v);
                // Tolerances: the DBC's resolution (0.001 m/s^2, 0.0001 rad).
                proptest::prop_assert!(a >= l.accel_min - 1e-3 && a <= l.accel_max + 1e-3, "{a}");
                proptest::prop_assert!((a - last_a).abs() <= l.accel_rate_max * dt + 2e-3);
                proptest::prop_assert!(st.abs() <= max + 1e-4, "{st} at {v} m/s (max {max})");
                let moved = (last_max - max).max(0.0);
                proptest::prop_assert!((st - last_s).abs() <= rate * dt + moved + 2e-4);
                (last_a, last_s, last_max) = (a, st, max);
            }
        }
    }
}
