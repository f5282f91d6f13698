//! Like openpilot's panda safety: one small module that knows the limits
//! (acceleration, its rate, steering angle and rate), the rolling counter and
//! the checksum, and nothing else. Planners and models cannot reach around it:
//! command frames are only built here.

use serde::Deserialize;
use thiserror::Error;

use crate::assets::{self, AssetError};
use crate::can::{CanFrame, Dbc, DbcError, encode_counted};
use crate::control::{Chassis, LateralLimits, SteerBounds, SteeringLimits};

#[derive(Debug, Clone, Deserialize)]
pub struct SafetyLimits {
    /// The hardest braking any command may ask for (a stop's), m/s².
    pub accel_min: f64,
    /// The most acceleration at any speed, m/s².
    pub accel_max: f64,
    pub accel_rate_max: f64,
    /// The longitudinal range by speed: at `accel_speed_points_mps`, these
    /// bounds, linear between and flat beyond.
    pub accel_speed_points_mps: Vec<f64>,
    pub accel_min_by_speed: Vec<f64>,
    pub accel_max_by_speed: Vec<f64>,
    pub steer_max: f64,
    pub steer_rate_max: f64,
    /// Lateral acceleration the steering may ask for at any speed, m/s².
    pub lateral_accel_max: f64,
    /// Lateral jerk the steering rate may cause at any speed, m/s³; None:
    /// not enforced (assets/vehicle/safety.toml says why).
    pub lateral_jerk_max: Option<f64>,
    /// How long after engaging the tighter transition limits hold, s.
    pub engage_transition_s: f64,
    pub engage_accel_min: f64,
    pub engage_accel_max: f64,
    pub engage_lateral_accel_max: f64,
    pub engage_lateral_jerk_max: f64,
    /// Periods without a valid frame of one message (from the DBC's
    /// GenMsgCycleTime) after which it counts as lost, and the floor, s.
    pub message_timeout_periods: f64,
    pub message_timeout_min_s: f64,
    /// Vehicle speed and the wheels' mean disagree when they differ by more
    /// than the larger of these, for this many control periods in a row.
    pub speed_disagreement_mps: f64,
    pub speed_disagreement_ratio: f64,
    pub speed_disagreement_periods: u32,
    /// Wrong counters on one message that revoke control.
    pub wrong_counter_budget: u32,
    /// Driver torque that counts as steering (an override), Nm.
    pub driver_torque_override_nm: f64,
    /// How long a trip waits for the vehicle to be ready, s.
    pub ready_wait_s: f64,
    /// Which control each of the driver's inputs takes back.
    pub overrides: OverrideRules,
    /// The live loop's real-time mode (`drive --realtime`).
    pub realtime: super::RealtimeSettings,
}

/// What one driver input takes back from the system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Yields {
    /// Everything: the system disengages (the trip ends).
    All,
    /// The pedals only, while the input lasts; the steering stays engaged.
    Longitudinal,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct OverrideRules {
    pub brake: Yields,
    pub steering: Yields,
    pub accelerator: Yields,
}

impl SafetyLimits {
    pub fn shipped() -> Result<SafetyLimits, AssetError> {
        let l: SafetyLimits = assets::parse_toml(assets::SAFETY)?;
        l.validate().map_err(|message| AssetError::Invalid {
            path: assets::SAFETY.0.into(),
            message,
        })?;
        Ok(l)
    }

    fn validate(&self) -> Result<(), String> {
        let positive = [
            self.accel_max,
            self.accel_rate_max,
            self.steer_max,
            self.steer_rate_max,
            self.lateral_accel_max,
            self.lateral_jerk_max.unwrap_or(1.0),
            self.engage_accel_max,
            self.engage_lateral_accel_max,
            self.engage_lateral_jerk_max,
            self.message_timeout_periods,
            self.speed_disagreement_mps,
            self.speed_disagreement_ratio,
            self.driver_torque_override_nm,
            self.ready_wait_s,
        ];
        let ok = positive.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.accel_min < 0.0
            && self.engage_accel_min < 0.0
            && self.engage_transition_s >= 0.0
            && self.message_timeout_min_s >= 0.0
            && self.speed_disagreement_periods > 0
            && self.wrong_counter_budget > 0;
        if !ok {
            return Err("limits must be positive (accel_min, engage_accel_min negative)".into());
        }
        let n = self.accel_speed_points_mps.len();
        if n == 0 || self.accel_min_by_speed.len() != n || self.accel_max_by_speed.len() != n {
            return Err("accel_speed_points_mps, accel_min_by_speed and accel_max_by_speed must be non-empty and of one length".into());
        }
        if self.accel_speed_points_mps.windows(2).any(|w| w[1] <= w[0]) {
            return Err("accel_speed_points_mps must rise".into());
        }
        let inside =
            |lo: f64, hi: f64| lo >= self.accel_min && lo < 0.0 && hi > 0.0 && hi <= self.accel_max;
        if !self
            .accel_min_by_speed
            .iter()
            .zip(&self.accel_max_by_speed)
            .all(|(lo, hi)| inside(*lo, *hi))
        {
            return Err("the by-speed acceleration bounds must lie inside [accel_min, accel_max] and bracket 0".into());
        }
        Ok(())
    }

    /// The acceleration a command may ask for at `speed` (m/s), (min, max).
    pub fn accel_bounds_at(&self, speed: f64) -> (f64, f64) {
        let v = speed.abs();
        (
            interpolate(&self.accel_speed_points_mps, &self.accel_min_by_speed, v),
            interpolate(&self.accel_speed_points_mps, &self.accel_max_by_speed, v),
        )
    }

    /// The steering bounds of a car of this geometry under these limits.
    pub fn steering(&self, chassis: &Chassis) -> SteeringLimits {
        let actuator = Chassis {
            max_steer_rad: chassis.max_steer_rad.min(self.steer_max),
            max_steer_rate: chassis.max_steer_rate.min(self.steer_rate_max),
            ..*chassis
        };
        SteeringLimits::new(
            &actuator,
            LateralLimits {
                accel_mps2: self.lateral_accel_max,
                jerk_mps3: self.lateral_jerk_max,
            },
        )
    }

    /// How long one message may go without a valid frame, s, given its
    /// period (s): `message_timeout_periods` periods, never under the floor.
    pub fn message_timeout_s(&self, period_s: f64) -> f64 {
        (self.message_timeout_periods * period_s).max(self.message_timeout_min_s)
    }
}

/// Piecewise-linear through (xs, ys), flat beyond the ends.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let (Some(&x0), Some(&y0)) = (xs.first(), ys.first()) else {
        return 0.0;
    };
    if x <= x0 {
        return y0;
    }
    for (w, v) in xs.windows(2).zip(ys.windows(2)) {
        if x <= w[1] {
            return v[0] + (v[1] - v[0]) * (x - w[0]) / (w[1] - w[0]);
        }
    }
    ys.last().copied().unwrap_or(y0)
}

/// Which controls the layer commands: all, or (the driver on the
/// accelerator) the steering only, the pedals left to the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Authority {
    Full,
    LateralOnly,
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
    steering: SteeringLimits,
    counter: u8,
    ready: bool,
    engaged: bool,
    /// Time since engaging, s (the transition limits hold at first).
    engaged_s: f64,
    last_accel: f64,
    last_steer: f64,
}

impl SafetyLayer {
    /// The layer for a car of this geometry (the speed-dependent steering
    /// limits go through its wheelbase and understeer gradient).
    pub fn new(dbc: Dbc, limits: SafetyLimits, chassis: Chassis) -> SafetyLayer {
        SafetyLayer {
            dbc,
            steering: limits.steering(&chassis),
            limits,
            counter: 0,
            ready: false,
            engaged: false,
            engaged_s: 0.0,
            last_accel: 0.0,
            last_steer: 0.0,
        }
    }

    pub fn limits(&self) -> &SafetyLimits {
        &self.limits
    }

    /// Whether the engage transition's tighter limits hold now.
    pub fn in_transition(&self) -> bool {
        self.engaged && self.engaged_s < self.limits.engage_transition_s
    }

    /// The road-wheel angle and rate allowed at `speed` (m/s) now.
    pub fn steer_limits_at(&self, speed: f64) -> SteerBounds {
        if self.in_transition() {
            self.steering
                .with_lateral(LateralLimits {
                    accel_mps2: self.limits.engage_lateral_accel_max,
                    jerk_mps3: Some(self.limits.engage_lateral_jerk_max),
                })
                .at(speed)
        } else {
            self.steering.at(speed)
        }
    }

    /// The acceleration range allowed at `speed` (m/s) now, (min, max).
    pub fn accel_limits_at(&self, speed: f64) -> (f64, f64) {
        let (lo, hi) = self.limits.accel_bounds_at(speed);
        if self.in_transition() {
            (
                lo.max(self.limits.engage_accel_min),
                hi.min(self.limits.engage_accel_max),
            )
        } else {
            (lo, hi)
        }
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
        self.engaged_s = 0.0;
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
    /// steering, limited in value and rate by the speed's limits. With
    /// `LateralOnly` the pedal frames go out disabled (the driver has them).
    /// `envelope_ok` is false when the matrix in force failed the envelope:
    /// nothing is sent then.
    pub fn commands(
        &mut self,
        accel: f64,
        steer: f64,
        speed: f64,
        dt: f64,
        envelope_ok: bool,
        authority: Authority,
    ) -> Result<Vec<CanFrame>, SafetyError> {
        if !envelope_ok && self.engaged {
            return Err(SafetyError::EnvelopeViolated);
        }
        let range = self.accel_limits_at(speed);
        self.limited(accel, steer, speed, dt, range, authority)
    }

    /// A stop's frames: braking only, down to the hardest deceleration
    /// (`accel_min`) whatever the speed, steering within its limits.
    pub fn stop_commands(
        &mut self,
        decel: f64,
        steer: f64,
        speed: f64,
        dt: f64,
    ) -> Result<Vec<CanFrame>, SafetyError> {
        let range = (self.limits.accel_min, 0.0);
        self.limited(decel, steer, speed, dt, range, Authority::Full)
    }

    fn limited(
        &mut self,
        accel: f64,
        steer: f64,
        speed: f64,
        dt: f64,
        (accel_lo, accel_hi): (f64, f64),
        authority: Authority,
    ) -> Result<Vec<CanFrame>, SafetyError> {
        if !self.engaged {
            return Err(SafetyError::NotEngaged);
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
        let dt = dt.clamp(1e-3, 1.0);
        let steer_bounds = self.steer_limits_at(speed);
        let rate = self.limits.accel_rate_max;
        // The driver on the accelerator: our acceleration is zero and, when
        // they let go, ramps from there at the rate limit.
        let wanted = if authority == Authority::Full {
            accel
        } else {
            0.0
        };
        // The rate first, then the range: where the speed has narrowed the
        // range faster than the rate could follow, the range wins.
        let a = wanted
            .clamp(self.last_accel - rate * dt, self.last_accel + rate * dt)
            .clamp(accel_lo, accel_hi);
        let s = steer_bounds.limit(self.last_steer, steer, dt);
        self.last_accel = a;
        self.last_steer = s;
        self.engaged_s += dt;
        let pedals = if authority == Authority::Full {
            1.0
        } else {
            0.0
        };
        let (throttle, brake) = if a >= 0.0 { (a, 0.0) } else { (0.0, -a) };
        let frames = vec![
            self.frame(
                "ACCEL_CMD",
                &[("ACCEL_CMD", throttle * pedals), ("ACCEL_ENABLE", pedals)],
            )?,
            self.frame(
                "BRAKE_CMD",
                &[
                    ("BRAKE_DECEL_CMD", brake * pedals),
                    ("BRAKE_ENABLE", pedals),
                ],
            )?,
            self.frame(
                "STEER_CMD",
                &[
                    ("STEER_ANGLE_CMD", s),
                    ("STEER_RATE_LIMIT", steer_bounds.rate_rad_s),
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

    /// A layer whose car reported ready at a straight wheel, engaged.
    fn engaged_layer() -> SafetyLayer {
        let mut s = layer();
        s.on_status(true, 0.0);
        s.engage().unwrap();
        s
    }

    fn decoded(f: &CanFrame) -> BTreeMap<String, f64> {
        Dbc::shipped().unwrap().decode(f).unwrap().1
    }

    #[test]
    fn engages_only_when_ready() {
        let mut s = layer();
        assert_eq!(s.engage().unwrap_err(), SafetyError::NotReady);
        assert_eq!(
            s.commands(1.0, 0.0, 0.0, 0.02, true, Authority::Full)
                .unwrap_err(),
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
        let mut s = engaged_layer();
        // A wild request: 50 m/s^2 and 2 rad of steering in one 20 ms period.
        let frames = s
            .commands(50.0, 2.0, 0.0, 0.02, true, Authority::Full)
            .unwrap();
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
            s.commands(50.0, 2.0, 0.0, 0.02, true, Authority::Full)
                .unwrap();
        }
        let frames = s
            .commands(50.0, 2.0, 0.0, 0.02, true, Authority::Full)
            .unwrap();
        assert!((decoded(&frames[0])["ACCEL_CMD"] - 3.0).abs() < 1e-3);
        assert!((decoded(&frames[2])["STEER_ANGLE_CMD"] - 0.45).abs() < 1e-3);
        // Braking goes out as a positive deceleration on BRAKE_CMD.
        for _ in 0..500 {
            s.commands(-9.0, 0.0, 0.0, 0.02, true, Authority::Full)
                .unwrap();
        }
        let frames = s
            .commands(-9.0, 0.0, 0.0, 0.02, true, Authority::Full)
            .unwrap();
        assert_eq!(decoded(&frames[0])["ACCEL_CMD"], 0.0);
        assert!((decoded(&frames[1])["BRAKE_DECEL_CMD"] - 5.0).abs() < 1e-3);
    }

    #[test]
    fn refuses_non_finite_and_envelope_violations() {
        let mut s = engaged_layer();
        assert_eq!(
            s.commands(f64::NAN, 0.0, 0.0, 0.02, true, Authority::Full)
                .unwrap_err(),
            SafetyError::NonFinite("acceleration")
        );
        assert_eq!(
            s.commands(0.0, f64::INFINITY, 0.0, 0.02, true, Authority::Full)
                .unwrap_err(),
            SafetyError::NonFinite("steering")
        );
        assert_eq!(
            s.commands(0.0, 0.0, f64::NAN, 0.02, true, Authority::Full)
                .unwrap_err(),
            SafetyError::NonFinite("speed")
        );
        assert_eq!(
            s.commands(0.0, 0.0, 0.0, 0.02, false, Authority::Full)
                .unwrap_err(),
            SafetyError::EnvelopeViolated
        );
    }

    /// A limits file that breaks one of its rules is refused, naming the
    /// rule, instead of driving the car under a limit nobody meant.
    #[test]
    fn a_limits_file_that_breaks_a_rule_is_refused_naming_it() {
        let shipped = SafetyLimits::shipped().unwrap();
        assert_eq!(shipped.validate(), Ok(()));
        let refused = |change: &dyn Fn(&mut SafetyLimits)| {
            let mut l = shipped.clone();
            change(&mut l);
            l.validate().unwrap_err()
        };
        for change in [
            &(|l: &mut SafetyLimits| l.accel_max = 0.0) as &dyn Fn(&mut SafetyLimits),
            &|l| l.lateral_accel_max = f64::NAN,
            &|l| l.lateral_jerk_max = Some(-1.0),
            &|l| l.accel_min = 0.0,
            &|l| l.engage_accel_min = 0.0,
            &|l| l.engage_transition_s = -0.1,
            &|l| l.message_timeout_min_s = -1.0,
            &|l| l.speed_disagreement_periods = 0,
            &|l| l.wrong_counter_budget = 0,
        ] {
            assert!(refused(change).starts_with("limits must be positive"));
        }
        // Allowed at their edges: no lateral-jerk limit (the rate limit
        // alone then), no engage transition, no floor under the timeouts.
        for change in [
            &(|l: &mut SafetyLimits| l.lateral_jerk_max = None) as &dyn Fn(&mut SafetyLimits),
            &|l| l.engage_transition_s = 0.0,
            &|l| l.message_timeout_min_s = 0.0,
        ] {
            let mut l = shipped.clone();
            change(&mut l);
            assert_eq!(l.validate(), Ok(()));
        }
        assert!(
            refused(&|l| {
                l.accel_max_by_speed.pop();
            })
            .contains("of one length")
        );
        assert!(
            refused(&|l| {
                l.accel_speed_points_mps.clear();
                l.accel_min_by_speed.clear();
                l.accel_max_by_speed.clear();
            })
            .contains("non-empty")
        );
        assert!(
            refused(&|l| l.accel_speed_points_mps[1] = l.accel_speed_points_mps[0])
                .contains("must rise")
        );
        let last = shipped.accel_max_by_speed.len() - 1;
        for change in [
            &(move |l: &mut SafetyLimits| l.accel_max_by_speed[last] = l.accel_max + 0.1)
                as &dyn Fn(&mut SafetyLimits),
            &|l| l.accel_min_by_speed[0] = l.accel_min - 0.1,
            &|l| l.accel_min_by_speed[0] = 0.0,
            &|l| l.accel_max_by_speed[0] = 0.0,
        ] {
            assert!(refused(change).contains("bracket 0"));
        }
    }

    /// The layer's own angle and rate caps hold even on a car whose
    /// actuator could do more, and the actuator's where it can do less.
    #[test]
    fn the_tighter_of_the_actuator_and_the_layer_bounds_the_steering() {
        let limits = SafetyLimits::shipped().unwrap();
        let chassis = crate::sim::VehicleParams::shipped().unwrap().chassis();
        // The standstill bounds of a car whose actuator does `k` times the
        // layer's limits.
        let bounds = |k: f64| {
            let actuator = Chassis {
                max_steer_rad: k * limits.steer_max,
                max_steer_rate: k * limits.steer_rate_max,
                ..chassis
            };
            let b = limits.steering(&actuator).at(0.0);
            (b.angle_rad, b.rate_rad_s)
        };
        assert_eq!(bounds(2.0), (limits.steer_max, limits.steer_rate_max));
        assert_eq!(
            bounds(0.5),
            (0.5 * limits.steer_max, 0.5 * limits.steer_rate_max)
        );
    }

    /// Ten periods of the message, never under the 0.2 s floor (openpilot's
    /// max(10 periods, 1 s), with our floor).
    #[test]
    fn a_message_times_out_after_ten_of_its_periods_or_the_floor() {
        let l = SafetyLimits::shipped().unwrap();
        assert_eq!(
            (l.message_timeout_periods, l.message_timeout_min_s),
            (10.0, 0.2)
        );
        assert!((l.message_timeout_s(0.1) - 1.0).abs() < 1e-12);
        assert!((l.message_timeout_s(0.05) - 0.5).abs() < 1e-12);
        assert_eq!(l.message_timeout_s(0.02), 0.2);
        assert_eq!(l.message_timeout_s(0.01), 0.2);
    }

    #[test]
    fn interpolation_is_flat_beyond_the_ends_and_zero_without_points() {
        let (xs, ys) = ([0.0, 10.0, 20.0], [-5.0, -4.0, -3.5]);
        assert_eq!(interpolate(&xs, &ys, -1.0), -5.0);
        assert_eq!(interpolate(&xs, &ys, 5.0), -4.5);
        assert_eq!(interpolate(&xs, &ys, 15.0), -3.75);
        assert_eq!(interpolate(&xs, &ys, 30.0), -3.5);
        assert_eq!(interpolate(&[], &[], 3.0), 0.0);
    }

    #[test]
    fn counter_rolls_and_checksums_verify() {
        let mut s = engaged_layer();
        let mut rx = RxChecker::new(Dbc::shipped().unwrap());
        let mut counters = vec![];
        for _ in 0..20 {
            let frames = s
                .commands(0.5, 0.01, 0.0, 0.02, true, Authority::Full)
                .unwrap();
            counters.push(decoded(&frames[2])["COUNTER"] as u8);
            for f in &frames {
                assert!(matches!(rx.check(f), FrameCheck::Accepted(_)), "{f:?}");
            }
        }
        assert_eq!(counters[..3], [1, 2, 3]);
        assert!(counters.contains(&0), "wraps at 16");
        assert!(rx.faults.is_empty());
    }

    /// The DBW_ENABLE frames (heartbeats, the engage request, the
    /// disengage request) take their turn in the same rolling counter.
    #[test]
    fn every_frame_the_layer_sends_takes_the_next_counter() {
        let mut s = layer();
        let mut counters = vec![];
        for _ in 0..9 {
            counters.push(decoded(&s.heartbeat().unwrap())["COUNTER"] as u8);
        }
        s.on_status(true, 0.0);
        counters.push(decoded(&s.engage().unwrap())["COUNTER"] as u8);
        for _ in 0..9 {
            counters.push(decoded(&s.disengage().unwrap())["COUNTER"] as u8);
        }
        let expected: Vec<u8> = (0..19).map(|i| i % 16).collect();
        assert_eq!(counters, expected);
    }

    /// Before the engagement the rate limit starts from the steering the
    /// car has; once engaged, from the layer's own last command (a status
    /// must not reset it), and a non-finite reading never becomes either.
    #[test]
    fn the_steering_rate_limit_starts_where_it_should() {
        let rate = |s: &SafetyLayer| s.steer_limits_at(5.0).rate_rad_s * 0.02;
        let steer_sent = |s: &mut SafetyLayer, ask: f64| {
            decoded(
                &s.commands(0.0, ask, 5.0, 0.02, true, Authority::Full)
                    .unwrap()[2],
            )["STEER_ANGLE_CMD"]
        };
        let mut s = layer();
        s.on_status(true, 0.1);
        s.on_status(true, f64::NAN);
        s.engage().unwrap();
        let r = rate(&s);
        // From the car's 0.1 rad, one step towards 0.
        let first = steer_sent(&mut s, 0.0);
        assert!((first - (0.1 - r)).abs() < 2e-3, "{first} vs {}", 0.1 - r);
        // Engaged: the car's reading does not move the start.
        s.on_status(true, -0.3);
        let second = steer_sent(&mut s, 0.0);
        assert!(
            (second - (first - r)).abs() < 2e-3,
            "{second} vs {}",
            first - r
        );
        // The acceleration the layer last allowed is what the stop ramps from.
        let f = s
            .commands(2.0, 0.0, 5.0, 0.02, true, Authority::Full)
            .unwrap();
        let sent = decoded(&f[0])["ACCEL_CMD"];
        assert!(sent > 0.0 && (s.last_accel() - sent).abs() < 2e-3, "{sent}");
    }

    #[test]
    fn bad_frames_are_dropped_and_counted() {
        let mut s = engaged_layer();
        let mut rx = RxChecker::new(Dbc::shipped().unwrap());
        let good = s
            .commands(0.5, 0.0, 0.0, 0.02, true, Authority::Full)
            .unwrap()
            .remove(0);
        assert!(matches!(rx.check(&good), FrameCheck::Accepted(_)));
        // The same frame again: its counter did not move.
        assert_eq!(
            rx.check(&good),
            FrameCheck::Dropped(FrameFault::StaleCounter)
        );
        let mut corrupt = s
            .commands(0.5, 0.0, 0.0, 0.02, true, Authority::Full)
            .unwrap()
            .remove(0);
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
        let b0 = s.steer_limits_at(0.0);
        assert_eq!(
            (b0.angle_rad, b0.rate_rad_s),
            (0.45, 0.4),
            "at a standstill the actuator's own limits"
        );
        // The paper's left turn: 30 km/h in a 23.89 m curve needs about
        // 0.12 rad (2.9 m/s^2); the limit leaves room for it.
        let b30 = s.steer_limits_at(30.0 / 3.6);
        assert!(b30.angle_rad > 0.13 && b30.angle_rad < 0.16, "{b30:?}");
        // At 100 km/h: 3.59 m/s^2 is about 0.02 rad of road-wheel angle
        // (and 3.59 m/s^3 would be about 0.02 rad/s).
        let b100 = s.steer_limits_at(100.0 / 3.6);
        assert!(b100.angle_rad < 0.021, "{b100:?}");
        match s.limits().lateral_jerk_max {
            Some(_) => assert!(b100.rate_rad_s < b0.rate_rad_s, "{b100:?}"),
            None => assert_eq!(b100.rate_rad_s, b0.rate_rad_s, "the actuator's rate"),
        }
        let mut last = b0;
        for v in 0..=40 {
            let b = s.steer_limits_at(v as f64);
            assert!(
                b.angle_rad <= last.angle_rad && b.rate_rad_s <= last.rate_rad_s,
                "limits never widen with speed ({v} m/s)"
            );
            last = b;
        }
    }

    #[test]
    fn acceleration_narrows_with_speed_as_iso_15622() {
        let l = SafetyLimits::shipped().unwrap();
        assert_eq!(l.accel_bounds_at(0.0), (-5.0, 3.0));
        assert_eq!(l.accel_bounds_at(5.0), (-5.0, 3.0));
        let (lo, hi) = l.accel_bounds_at(12.5);
        assert!(
            (lo + 4.25).abs() < 1e-9 && (hi - 2.5).abs() < 1e-9,
            "{lo} {hi}"
        );
        assert_eq!(l.accel_bounds_at(20.0), (-3.5, 2.0));
        assert_eq!(l.accel_bounds_at(40.0), (-3.5, 2.0));
    }

    #[test]
    fn engaging_holds_the_transition_limits_for_their_time() {
        let mut s = engaged_layer();
        assert!(s.in_transition());
        let l = s.limits().clone();
        let ticks = (l.engage_transition_s / 0.02).round() as usize;
        let mut top: f64 = 0.0;
        for _ in 0..ticks - 1 {
            let f = s
                .commands(3.0, 0.0, 10.0, 0.02, true, Authority::Full)
                .unwrap();
            top = top.max(decoded(&f[0])["ACCEL_CMD"]);
            assert!(s.in_transition());
        }
        assert!((top - l.engage_accel_max).abs() < 1e-3, "{top}");
        // Transition steering at 10 m/s: 1.0 m/s^3 is a third of the rate.
        let tight = s.steer_limits_at(10.0).rate_rad_s;
        s.commands(3.0, 0.0, 10.0, 0.02, true, Authority::Full)
            .unwrap();
        assert!(!s.in_transition());
        let nominal = s.steer_limits_at(10.0).rate_rad_s;
        assert!(tight < nominal * 0.3, "{tight} vs {nominal}");
        let mut later = 0.0;
        for _ in 0..100 {
            let f = s
                .commands(3.0, 0.0, 10.0, 0.02, true, Authority::Full)
                .unwrap();
            later = decoded(&f[0])["ACCEL_CMD"];
        }
        let (_, hi) = l.accel_bounds_at(10.0);
        assert!((later - hi).abs() < 1e-3, "{later} vs {hi}");
        // The transition is over at its length exactly (quarter-second
        // steps add up to 1 s without rounding).
        assert_eq!(l.engage_transition_s, 1.0);
        let mut s = engaged_layer();
        for _ in 0..3 {
            s.commands(0.0, 0.0, 10.0, 0.25, true, Authority::Full)
                .unwrap();
        }
        assert!(s.in_transition());
        s.commands(0.0, 0.0, 10.0, 0.25, true, Authority::Full)
            .unwrap();
        assert!(!s.in_transition());
    }

    #[test]
    fn lateral_only_sends_the_pedals_disabled_and_ramps_back() {
        let mut s = engaged_layer();
        for _ in 0..200 {
            s.commands(1.5, 0.0, 10.0, 0.02, true, Authority::Full)
                .unwrap();
        }
        let f = s
            .commands(1.5, 0.05, 10.0, 0.02, true, Authority::LateralOnly)
            .unwrap();
        assert_eq!(decoded(&f[0])["ACCEL_ENABLE"], 0.0);
        assert_eq!(decoded(&f[0])["ACCEL_CMD"], 0.0);
        assert_eq!(decoded(&f[1])["BRAKE_ENABLE"], 0.0);
        assert_eq!(decoded(&f[2])["STEER_ENABLE"], 1.0);
        assert!(
            decoded(&f[2])["STEER_ANGLE_CMD"] > 0.0,
            "steering stays ours"
        );
        for _ in 0..100 {
            s.commands(1.5, 0.0, 10.0, 0.02, true, Authority::LateralOnly)
                .unwrap();
        }
        // The pedal let go: from zero at the rate limit, not a step to 1.5.
        let f = s
            .commands(1.5, 0.0, 10.0, 0.02, true, Authority::Full)
            .unwrap();
        let a = decoded(&f[0])["ACCEL_CMD"];
        assert!((a - 0.2).abs() < 1e-3, "{a}");
    }

    #[test]
    fn a_stop_may_brake_harder_than_the_speed_allows_but_never_accelerates() {
        let mut s = engaged_layer();
        let mut last = 0.0;
        for _ in 0..200 {
            let f = s.stop_commands(-5.0, 0.0, 30.0, 0.02).unwrap();
            last = decoded(&f[1])["BRAKE_DECEL_CMD"];
            assert_eq!(decoded(&f[0])["ACCEL_CMD"], 0.0);
        }
        assert!((last - 5.0).abs() < 1e-3, "{last}");
        let f = s.stop_commands(2.0, 0.0, 30.0, 0.02).unwrap();
        assert_eq!(decoded(&f[0])["ACCEL_CMD"], 0.0);
    }

    /// Autoware's vehicle_cmd_gate test, on our simulated car: steering
    /// asked for as a sine far beyond the limits, at several speeds, through
    /// the layer; the car's lateral acceleration and jerk (each averaged
    /// over 0.1 s, as a passenger feels them) stay within 1.1 times the
    /// configured limits. From 6 m/s: at 5 m/s a hard turn slows the car
    /// into the simulator's kinematic/dynamic blend (3-5 m/s), whose switch
    /// adds its own jerk (4.6 m/s^3 measured there; see README).
    #[test]
    fn sine_steering_keeps_the_car_within_the_lateral_limits() {
        use crate::sim::{Actuators, VehicleParams, VehicleSim, VehicleState};
        let params = VehicleParams::shipped().unwrap();
        let l = SafetyLimits::shipped().unwrap();
        let dt = 0.02;
        let mut worst = vec![];
        for v in [6.0, 10.0, 20.0, 30.0] {
            for hz in [0.25, 1.0] {
                let mut s = engaged_layer();
                let start = VehicleState {
                    vx: v,
                    ..VehicleState::default()
                };
                let mut car = VehicleSim::new(params.clone(), start, 1.0);
                let dbc = Dbc::shipped().unwrap();
                let (mut ay, mut peak_ay) = (vec![], 0.0f64);
                // Read past the engage transition and the first swing: the
                // spans ending after 2 s.
                let mut first_read = None;
                for k in 0..(12.0 / dt) as usize {
                    let t = k as f64 * dt;
                    let st = car.state;
                    let ask = 0.4 * (2.0 * std::f64::consts::PI * hz * t).sin();
                    let hold = 0.5 * (v - st.vx);
                    let frames = s
                        .commands(hold, ask, st.vx, dt, true, Authority::Full)
                        .unwrap();
                    let got = |i: usize, sig: &str| dbc.decode(&frames[i]).unwrap().1[sig];
                    car.command(Actuators {
                        accel: got(0, "ACCEL_CMD") - got(1, "BRAKE_DECEL_CMD"),
                        steer: got(2, "STEER_ANGLE_CMD"),
                    });
                    car.advance(dt);
                    ay.push(car.state.ay);
                    // Past the engage transition and the first swing.
                    if t > 2.0 && ay.len() > 10 {
                        let n = ay.len();
                        first_read.get_or_insert(n - 10);
                        let now: f64 = ay[n - 5..].iter().sum::<f64>() / 5.0;
                        peak_ay = peak_ay.max(now.abs());
                    }
                }
                let peak_jerk = first_read.map_or(0.0, |from| {
                    crate::eval::peak_jerk_of_means(&ay[from..], dt, 5)
                });
                eprintln!(
                    "{v} m/s, {hz} Hz: peak lateral accel {peak_ay:.2} m/s2, jerk {peak_jerk:.2} m/s3"
                );
                worst.push((v, hz, peak_ay, peak_jerk));
            }
        }
        for (v, hz, peak_ay, peak_jerk) in worst {
            assert!(
                peak_ay <= 1.1 * l.lateral_accel_max,
                "{v} m/s {hz} Hz: a_y {peak_ay}"
            );
            if let Some(j) = l.lateral_jerk_max {
                assert!(peak_jerk <= 1.1 * j, "{v} m/s {hz} Hz: jerk {peak_jerk}");
            }
        }
    }

    proptest::proptest! {
        /// Whoever holds which control: with the driver on the accelerator
        /// the pedal frames go out disabled and carry nothing; once
        /// disengaged (a takeover, a revoked link) no command frame is
        /// built at all, only a stop's, and a stop never accelerates.
        #[test]
        fn a_disengaged_or_pedal_less_layer_sends_nothing_it_should_not(
            asks in proptest::collection::vec((-50.0f64..50.0, -3.0f64..3.0, 0.0f64..40.0, proptest::bool::ANY), 1..120),
            cut in 0usize..120,
        ) {
            let mut s = engaged_layer();
            let dbc = Dbc::shipped().unwrap();
            let decoded = |f: &CanFrame| dbc.decode(f).unwrap().1;
            for (i, (accel, steer, v, pedals_ours)) in asks.into_iter().enumerate() {
                if i == cut {
                    s.disengage().unwrap();
                }
                let authority = if pedals_ours { Authority::Full } else { Authority::LateralOnly };
                match s.commands(accel, steer, v, 0.02, true, authority) {
                    Ok(frames) => {
                        proptest::prop_assert!(i < cut, "a frame after disengaging");
                        if !pedals_ours {
                            proptest::prop_assert_eq!(decoded(&frames[0])["ACCEL_ENABLE"], 0.0);
                            proptest::prop_assert_eq!(decoded(&frames[0])["ACCEL_CMD"], 0.0);
                            proptest::prop_assert_eq!(decoded(&frames[1])["BRAKE_ENABLE"], 0.0);
                            proptest::prop_assert_eq!(decoded(&frames[1])["BRAKE_DECEL_CMD"], 0.0);
                        }
                    }
                    Err(e) => proptest::prop_assert!(i >= cut && e == SafetyError::NotEngaged, "{e}"),
                }
                proptest::prop_assert_eq!(
                    s.stop_commands(accel, steer, v, 0.02).is_ok(),
                    i < cut
                );
            }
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
            let mut s = engaged_layer();
            let l = s.limits().clone();
            let dbc = Dbc::shipped().unwrap();
            let decoded = |f: &CanFrame| dbc.decode(f).unwrap().1;
            let dt = 0.02;
            let (mut v, mut last_a, mut last_s) = (v0, 0.0, 0.0);
            let mut last_max = s.steer_limits_at(v).angle_rad;
            let mut last_range = s.accel_limits_at(v);
            for (accel, steer, dv) in asks {
                v = (v + dv).clamp(0.0, 40.0);
                // Limits as they stand for this frame (the transition may
                // end with it; the limits then only widen).
                let (lo, hi) = s.accel_limits_at(v);
                let b = s.steer_limits_at(v);
                let frames = s.commands(accel, steer, v, dt, true, Authority::Full).unwrap();
                let a = decoded(&frames[0])["ACCEL_CMD"] - decoded(&frames[1])["BRAKE_DECEL_CMD"];
                let st = decoded(&frames[2])["STEER_ANGLE_CMD"];
                let (max, rate) = (b.angle_rad, b.rate_rad_s);
                // Tolerances: the DBC's resolution (0.001 m/s^2, 0.0001 rad).
                proptest::prop_assert!(a >= lo - 1e-3 && a <= hi + 1e-3, "{a} at {v} m/s ({lo}, {hi})");
                proptest::prop_assert!(a >= l.accel_min - 1e-3 && a <= l.accel_max + 1e-3, "{a}");
                let narrowed = (last_range.1 - hi).max(lo - last_range.0).max(0.0);
                proptest::prop_assert!((a - last_a).abs() <= l.accel_rate_max * dt + narrowed + 2e-3);
                last_range = (lo, hi);
                proptest::prop_assert!(st.abs() <= max + 1e-4, "{st} at {v} m/s (max {max})");
                let moved = (last_max - max).max(0.0);
                proptest::prop_assert!((st - last_s).abs() <= rate * dt + moved + 2e-4);
                (last_a, last_s, last_max) = (a, st, max);
            }
        }
    }
}
