//! Longitudinal speed controller: the paper's alpha = Kp e + Ki sum(e dt) + Kd de/dt
//! on the speed error, with what a real one needs around it: conditional
//! integration (anti-windup), a bounded integral term, a low-pass filtered
//! derivative, acceleration limits and a jerk (rate) limit on the output.

use serde::Deserialize;

use crate::domain::ActionMatrix;

#[derive(Debug, Clone, Deserialize)]
pub struct PidSettings {
    pub accel_min: f64,
    pub accel_max: f64,
    pub jerk_min: f64,
    pub jerk_max: f64,
    /// Below this Kp the acceleration and jerk ceilings scale with
    /// Kp / `gentle_below_kp` (assets/control/controller.toml says why).
    pub gentle_below_kp: f64,
    pub gentle_accel_floor: f64,
    pub gentle_jerk_floor: f64,
    pub derivative_filter_tau_s: f64,
    pub integral_term_limit: f64,
}

impl PidSettings {
    /// The acceleration and jerk ceilings (m/s^2, m/s^3) for a matrix with
    /// this Kp: the full limits from `gentle_below_kp` up, scaled down
    /// below it, never under the floors nor over the full limits.
    pub fn ceilings(&self, kp: f64) -> (f64, f64) {
        let k = (kp / self.gentle_below_kp).clamp(0.0, 1.0);
        let scale = |full: f64, floor: f64| (full * k).max(floor.min(full));
        (
            scale(self.accel_max, self.gentle_accel_floor),
            scale(self.jerk_max, self.gentle_jerk_floor),
        )
    }
}

#[derive(Debug, Clone)]
pub(crate) struct SpeedPid {
    settings: PidSettings,
    integral: f64,
    last_error: Option<f64>,
    derivative: f64,
    last_command: f64,
}

impl SpeedPid {
    pub fn new(settings: PidSettings) -> SpeedPid {
        SpeedPid {
            settings,
            integral: 0.0,
            last_error: None,
            derivative: 0.0,
            last_command: 0.0,
        }
    }

    #[cfg(test)]
    pub fn settings(&self) -> &PidSettings {
        &self.settings
    }

    /// Starts from rest, or after a takeover, with the actuator at `accel`.
    pub(crate) fn reset(&mut self, accel: f64) {
        self.integral = 0.0;
        self.last_error = None;
        self.derivative = 0.0;
        self.last_command = accel;
    }

    /// One control period: acceleration command (m/s^2) for the speed error
    /// `v_ref - v`, with gains from the matrix in force.
    pub fn step(&mut self, v_ref: f64, v: f64, m: &ActionMatrix, dt: f64) -> f64 {
        let s = &self.settings;
        let e = v_ref - v;
        let raw_derivative = match self.last_error {
            Some(prev) => (e - prev) / dt,
            None => 0.0,
        };
        self.last_error = Some(e);
        let alpha = dt / (s.derivative_filter_tau_s + dt);
        self.derivative += alpha * (raw_derivative - self.derivative);

        let candidate_integral = self.integral + e * dt;
        let i_term =
            |integral: f64| (m.ki * integral).clamp(-s.integral_term_limit, s.integral_term_limit);
        let unclamped = m.kp * e + i_term(candidate_integral) + m.kd * self.derivative;
        let (accel_max, jerk_max) = s.ceilings(m.kp);
        let saturated = unclamped.clamp(s.accel_min, accel_max);
        let lo = self.last_command + s.jerk_min * dt;
        let hi = self.last_command + jerk_max * dt;
        let command = saturated.clamp(lo, hi);
        // Anti-windup: integrate only while the output is not limited in the
        // direction the error pushes; and never let the stored integral exceed
        // what the bounded integral term can use.
        let limited_up = command < unclamped && e > 0.0;
        let limited_down = command > unclamped && e < 0.0;
        if !(limited_up || limited_down) {
            self.integral = candidate_integral;
            if m.ki > 0.0 {
                let cap = s.integral_term_limit / m.ki;
                self.integral = self.integral.clamp(-cap, cap);
            }
        }
        self.last_command = command;
        command
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerConfig;
    use crate::policy::Ranges;

    fn pid() -> SpeedPid {
        SpeedPid::new(ControllerConfig::shipped().unwrap().pid)
    }

    /// First-order actuator plus integrator: the plant the PID sees.
    fn step_response(m: &ActionMatrix, v0: f64, v_ref: f64, seconds: f64) -> (Vec<f64>, Vec<f64>) {
        let mut c = pid();
        let dt = 0.02;
        let (mut v, mut a) = (v0, 0.0);
        let (mut speeds, mut cmds) = (vec![], vec![]);
        for _ in 0..(seconds / dt) as usize {
            let cmd = c.step(v_ref, v, m, dt);
            a += (cmd - a) * dt / 0.3;
            v = (v + a * dt).max(0.0);
            speeds.push(v);
            cmds.push(cmd);
        }
        (speeds, cmds)
    }

    #[test]
    fn equals_the_paper_formula_when_no_limit_binds() {
        let mut c = pid();
        let m = ActionMatrix {
            kp: 0.5,
            ki: 0.2,
            kd: 0.1,
            w_lat: 1.0,
            w_heading: 0.1,
            w_steer: 1.0,
        };
        let dt = 0.02;
        let e: f64 = 0.5;
        // Start with the actuator where the P term is, so the jerk limit does not bind.
        c.reset(m.kp * e);
        let mut sum = 0.0;
        for _ in 0..100 {
            sum += e * dt;
            let u = c.step(10.5, 10.0, &m, dt);
            // Constant error: the derivative term is zero.
            let expected = m.kp * e + m.ki * sum;
            assert!((u - expected).abs() < 1e-12, "{u} vs {expected}");
        }
    }

    #[test]
    fn step_response_settles_without_overshoot_beyond_limits() {
        let ranges = Ranges::shipped().unwrap();
        let s = pid().settings().clone();
        for style in crate::policy::Style::ALL {
            let m =
                ranges.style_matrix(style, Some(crate::domain::ScenarioKind::Acceleration), 0.5);
            let (speeds, cmds) = step_response(&m, 0.0, 13.89, 40.0);
            let peak = speeds.iter().cloned().fold(0.0, f64::max);
            assert!(peak <= 13.89 * 1.05, "{style}: overshoot to {peak}");
            let last = *speeds.last().unwrap();
            assert!((last - 13.89).abs() < 0.1, "{style}: settles at {last}");
            for w in cmds.windows(2) {
                let jerk = (w[1] - w[0]) / 0.02;
                assert!(jerk <= s.jerk_max + 1e-9 && jerk >= s.jerk_min - 1e-9);
            }
            assert!(cmds.iter().all(|&a| a <= s.accel_max && a >= s.accel_min));
        }
    }

    #[test]
    fn anti_windup_limits_overshoot_after_long_saturation() {
        // A huge error saturates the output for many seconds: without anti-windup
        // the integral would make the speed overshoot badly afterwards.
        let m = ActionMatrix {
            kp: 0.5,
            ki: 0.4,
            kd: 0.0,
            w_lat: 1.0,
            w_heading: 0.1,
            w_steer: 1.0,
        };
        let (speeds, _) = step_response(&m, 0.0, 25.0, 60.0);
        let peak = speeds.iter().cloned().fold(0.0, f64::max);
        assert!(peak < 25.0 * 1.06, "peak {peak}");
    }

    #[test]
    fn aggressive_gains_reach_the_target_sooner() {
        let r = Ranges::shipped().unwrap();
        let t_reach = |style| {
            let m = r.style_matrix(style, Some(crate::domain::ScenarioKind::Acceleration), 0.5);
            let (speeds, _) = step_response(&m, 0.0, 13.89, 40.0);
            speeds.iter().position(|&v| v > 13.89 * 0.95).unwrap() as f64 * 0.02
        };
        let (c, a) = (
            t_reach(crate::policy::Style::Conservative),
            t_reach(crate::policy::Style::Aggressive),
        );
        assert!(a < c, "aggressive {a} s vs conservative {c} s");
    }

    #[test]
    fn the_ceilings_scale_with_kp_below_the_moderate_band_only() {
        let s = pid().settings().clone();
        // The shipped file: 0.8, floors 1.3 m/s^2 and 1.0 m/s^3, full 3.0 and 2.0.
        assert_eq!(s.ceilings(0.8), (3.0, 2.0));
        assert_eq!(s.ceilings(2.5), (3.0, 2.0));
        let (a, j) = s.ceilings(0.6);
        assert!(
            (a - 2.25).abs() < 1e-12 && (j - 1.5).abs() < 1e-12,
            "{a} {j}"
        );
        assert_eq!(s.ceilings(0.3), (1.3, 1.0));
        assert_eq!(s.ceilings(0.0), (1.3, 1.0));
    }

    /// Pulling away with a large speed error every matrix saturates; a
    /// gentle one now saturates lower, and brakes as hard as any.
    #[test]
    fn a_gentle_matrix_pulls_away_gently_and_still_brakes_fully() {
        let s = pid().settings().clone();
        let matrix = |kp| ActionMatrix {
            kp,
            ki: 0.05,
            kd: 0.0,
            w_lat: 1.0,
            w_heading: 0.1,
            w_steer: 1.0,
        };
        let peaks = |m: &ActionMatrix, v0, v_ref| {
            let (_, cmds) = step_response(m, v0, v_ref, 20.0);
            let up = cmds.iter().cloned().fold(f64::MIN, f64::max);
            let down = cmds.iter().cloned().fold(f64::MAX, f64::min);
            let rate = cmds
                .windows(2)
                .map(|w| (w[1] - w[0]) / 0.02)
                .fold(f64::MIN, f64::max);
            (up, down, rate)
        };
        let (up, _, rate) = peaks(&matrix(0.4), 0.0, 13.89);
        assert!((up - 1.5).abs() < 1e-9, "gentle launch peaks at {up}");
        assert!((rate - 1.0).abs() < 1e-9, "gentle launch jerk {rate}");
        let (up, _, rate) = peaks(&matrix(1.0), 0.0, 13.89);
        assert!((up - s.accel_max).abs() < 1e-9 && (rate - s.jerk_max).abs() < 1e-9);
        let (_, down, _) = peaks(&matrix(0.4), 25.0, 0.0);
        assert!((down - s.accel_min).abs() < 1e-9, "gentle braking {down}");
    }

    #[test]
    fn derivative_is_filtered() {
        let mut c = pid();
        let m = ActionMatrix {
            kp: 0.0,
            ki: 0.0,
            kd: 0.3,
            w_lat: 1.0,
            w_heading: 0.1,
            w_steer: 1.0,
        };
        c.step(10.0, 10.0, &m, 0.02);
        // A 1 m/s error step: raw derivative 50 m/s^2 would ask 15 m/s^2.
        let u = c.step(11.0, 10.0, &m, 0.02);
        assert!(u <= 0.3 * 50.0 * 0.02 / 0.12 + 1e-9);
    }
}
