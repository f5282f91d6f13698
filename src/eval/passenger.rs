//! Simulated passengers for the paper's human-in-the-loop experiments: hidden
//! comfort tolerances, an urgency, their own instructions; what they feel on
//! a trip, when they take over, and how they rate it afterwards.
//!
//! The policy under test never sees any of this: only the instruction text,
//! the camera frame and the memory the passenger's ratings build.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::assets::{self, AssetError};
use crate::domain::ScenarioKind;
use crate::policy::Style;
use crate::sim::Sample;
use crate::sim::{NodeCommand, OverrideKind};

/// `assets/eval/study.toml`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct StudyConfig {
    pub feel_time_constant_s: f64,
    pub impatience_time_constant_s: f64,
    pub takeover_margin: f64,
    pub takeover_after_s: f64,
    pub style_tolerance_scale: PerStyle,
    pub style_speed_lag_mps: PerStyle,
    pub rating_bounds: RatingBounds,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PerStyle {
    pub conservative: f64,
    pub moderate: f64,
    pub aggressive: f64,
}

impl PerStyle {
    pub fn get(&self, s: Style) -> f64 {
        match s {
            Style::Conservative => self.conservative,
            Style::Moderate => self.moderate,
            Style::Aggressive => self.aggressive,
        }
    }
}

#[derive(Debug, Clone, Copy, Deserialize)]
pub(crate) struct RatingBounds {
    #[serde(rename = "5")]
    pub five: f64,
    #[serde(rename = "4")]
    pub four: f64,
    #[serde(rename = "3")]
    pub three: f64,
    #[serde(rename = "2")]
    pub two: f64,
}

impl RatingBounds {
    /// The rating 1-5 for a felt/tolerance ratio (above the last bound: 1).
    pub fn rating(&self, ratio: f64) -> u8 {
        if ratio <= self.five {
            5
        } else if ratio <= self.four {
            4
        } else if ratio <= self.three {
            3
        } else if ratio <= self.two {
            2
        } else {
            1
        }
    }
}

impl StudyConfig {
    pub fn shipped() -> Result<StudyConfig, AssetError> {
        assets::parse_toml(assets::STUDY)
    }
}

/// Hidden comfort limits (felt, i.e. smoothed, values).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Tolerance {
    pub accel_mps2: f64,
    pub decel_mps2: f64,
    pub jerk_mps3: f64,
    pub lat_accel_mps2: f64,
    pub lat_jerk_mps3: f64,
    /// Shortest time gap to the car ahead they accept, s.
    pub min_time_gap_s: f64,
    pub min_ttc_s: f64,
}

impl Tolerance {
    fn scaled(&self, k: f64) -> Tolerance {
        Tolerance {
            accel_mps2: self.accel_mps2 * k,
            decel_mps2: self.decel_mps2 * k,
            jerk_mps3: self.jerk_mps3 * k,
            lat_accel_mps2: self.lat_accel_mps2 * k,
            lat_jerk_mps3: self.lat_jerk_mps3 * k,
            // Closer is "more": a tolerant passenger accepts a shorter gap.
            min_time_gap_s: self.min_time_gap_s / k,
            min_ttc_s: self.min_ttc_s / k,
        }
    }
}

/// One thing a passenger says, with its hidden truth.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct StudyInstruction {
    pub text: String,
    /// Directness 1 (explicit) to 3 (implicit), as in the paper.
    pub level: u8,
    pub scenario: ScenarioKind,
    /// What they really want (never shown to the policy).
    pub style: Style,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatedPassenger {
    pub name: String,
    pub tolerance: Tolerance,
    /// 0 = never impatient, 1 = the study's norm, 2 = twice as quick to lose patience.
    pub urgency: f64,
    /// Words they use when rating, by what bothered them.
    #[serde(default)]
    pub phrases: Phrases,
    pub instructions: Vec<StudyInstruction>,
}

/// How a passenger says what was wrong (their own ways of speaking).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Phrases {
    pub lateral: String,
    pub steering: String,
    pub braking: String,
    pub acceleration: String,
    pub jerk: String,
    pub too_close: String,
    pub too_slow: String,
    pub fine: String,
}

impl Default for Phrases {
    fn default() -> Self {
        Phrases {
            lateral: "the turn threw me around".into(),
            steering: "the steering was jerky and abrupt".into(),
            braking: "the braking was too harsh".into(),
            acceleration: "it accelerated too hard".into(),
            jerk: "the ride was jerky and rough".into(),
            too_close: "we got too close to the car ahead, scary".into(),
            too_slow: "too slow, I was late".into(),
            fine: "fine".into(),
        }
    }
}

#[derive(Debug, Error)]
pub enum PassengerError {
    #[error("{path}: {why}")]
    Read { path: String, why: String },
    #[error("{path}: {why}")]
    Invalid { path: String, why: String },
    #[error("{0}: no passenger files (*.toml) there")]
    Empty(String),
}

impl SimulatedPassenger {
    pub fn load(path: &Path) -> Result<SimulatedPassenger, PassengerError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PassengerError::Read {
            path: shown.clone(),
            why: e.to_string(),
        })?;
        let p: SimulatedPassenger = toml::from_str(&text).map_err(|e| PassengerError::Read {
            path: shown.clone(),
            why: e.to_string(),
        })?;
        p.validate()
            .map_err(|why| PassengerError::Invalid { path: shown, why })?;
        Ok(p)
    }

    /// Every `*.toml` in `dir`, by file name.
    pub fn load_dir(dir: &Path) -> Result<Vec<SimulatedPassenger>, PassengerError> {
        let shown = dir.display().to_string();
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| PassengerError::Read {
                path: shown.clone(),
                why: e.to_string(),
            })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(PassengerError::Empty(shown));
        }
        files.iter().map(|f| SimulatedPassenger::load(f)).collect()
    }

    fn validate(&self) -> Result<(), String> {
        crate::memory::validate_name(&self.name).map_err(|e| e.to_string())?;
        let t = &self.tolerance;
        let all = [
            t.accel_mps2,
            t.decel_mps2,
            t.jerk_mps3,
            t.lat_accel_mps2,
            t.lat_jerk_mps3,
            t.min_time_gap_s,
            t.min_ttc_s,
        ];
        if all.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err("every tolerance must be a positive number".into());
        }
        if !(0.0..=5.0).contains(&self.urgency) {
            return Err(format!("urgency {} is outside 0..5", self.urgency));
        }
        if self.instructions.is_empty() {
            return Err("no instructions".into());
        }
        for i in &self.instructions {
            if !(1..=3).contains(&i.level) {
                return Err(format!("{:?}: level {} is not 1, 2 or 3", i.text, i.level));
            }
            if i.text.trim().is_empty() {
                return Err("an instruction with no text".into());
            }
        }
        Ok(())
    }
}

/// What bothered the passenger most.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Discomfort {
    Lateral,
    LateralJerk,
    Braking,
    Acceleration,
    Jerk,
    TooClose,
    TooSlow,
}

impl Discomfort {
    /// Which control a passenger grabs for it.
    pub fn takeover(self) -> OverrideKind {
        match self {
            Discomfort::Lateral | Discomfort::LateralJerk => OverrideKind::Steer,
            Discomfort::TooSlow => OverrideKind::Accel,
            _ => OverrideKind::Brake,
        }
    }
}

/// A passenger riding one trip: feels each sample, decides whether to take
/// over, and keeps the peaks for the rating.
pub(crate) struct Rider {
    tolerance: Tolerance,
    speed_lag_mps: f64,
    tau: f64,
    tau_lag: f64,
    margin: f64,
    after_s: f64,
    ax: Option<f64>,
    ay: Option<f64>,
    jx: f64,
    jy: f64,
    lag: f64,
    last_t: f64,
    over_since: Option<(f64, Discomfort)>,
    /// Largest ratio felt / tolerance, per discomfort.
    pub peaks: Vec<(Discomfort, f64)>,
    pub took_over: Option<(f64, Discomfort)>,
    /// Still holding what they grabbed (the accelerator is let go once the
    /// car has caught up; the brake and the wheel end the trip).
    holding: bool,
}

impl Rider {
    pub fn new(passenger: &SimulatedPassenger, wants: Style, config: &StudyConfig) -> Rider {
        let lag = if passenger.urgency > 0.0 {
            config.style_speed_lag_mps.get(wants) / passenger.urgency
        } else {
            f64::INFINITY
        };
        Rider {
            tolerance: passenger
                .tolerance
                .scaled(config.style_tolerance_scale.get(wants)),
            speed_lag_mps: lag,
            tau: config.feel_time_constant_s,
            tau_lag: config.impatience_time_constant_s,
            margin: config.takeover_margin,
            after_s: config.takeover_after_s,
            ax: None,
            ay: None,
            jx: 0.0,
            jy: 0.0,
            lag: 0.0,
            last_t: 0.0,
            over_since: None,
            peaks: Vec::new(),
            took_over: None,
            holding: false,
        }
    }

    fn peak(&mut self, d: Discomfort, ratio: f64) {
        match self.peaks.iter_mut().find(|(k, _)| *k == d) {
            Some((_, r)) => *r = r.max(ratio),
            None => self.peaks.push((d, ratio)),
        }
    }

    /// Feels one sample; returns the control to take when the passenger
    /// takes over now (once per trip).
    pub fn feel(&mut self, s: &Sample) -> Option<NodeCommand> {
        let dt = (s.t - self.last_t).max(1e-3);
        self.last_t = s.t;
        let k = dt / (self.tau + dt);
        let (ax_prev, ay_prev) = (self.ax.unwrap_or(s.ax), self.ay.unwrap_or(s.ay));
        let ax = ax_prev + k * (s.ax - ax_prev);
        let ay = ay_prev + k * (s.ay - ay_prev);
        self.jx += k * ((ax - ax_prev) / dt - self.jx);
        self.jy += k * ((ay - ay_prev) / dt - self.jy);
        let k_lag = dt / (self.tau_lag + dt);
        self.lag += k_lag * ((s.v_ref - s.vx).max(0.0) - self.lag);
        self.ax = Some(ax);
        self.ay = Some(ay);
        let t = self.tolerance;
        let mut ratios = vec![
            (Discomfort::Acceleration, ax.max(0.0) / t.accel_mps2),
            (Discomfort::Braking, (-ax).max(0.0) / t.decel_mps2),
            (Discomfort::Jerk, self.jx.abs() / t.jerk_mps3),
            (Discomfort::Lateral, ay.abs() / t.lat_accel_mps2),
            (Discomfort::LateralJerk, self.jy.abs() / t.lat_jerk_mps3),
            (Discomfort::TooSlow, self.lag / self.speed_lag_mps),
        ];
        if let (Some(gap), Some(closing)) = (s.lead_gap, s.closing_speed) {
            if s.vx > 1.0 {
                ratios.push((
                    Discomfort::TooClose,
                    t.min_time_gap_s / (gap / s.vx).max(1e-3),
                ));
            }
            if closing > 0.1 {
                ratios.push((
                    Discomfort::TooClose,
                    t.min_ttc_s / (gap / closing).max(1e-3),
                ));
            }
        }
        let mut worst: Option<(Discomfort, f64)> = None;
        for (d, r) in ratios {
            self.peak(d, r);
            if worst.is_none_or(|(_, w)| r > w) {
                worst = Some((d, r));
            }
        }
        if let Some((_, what)) = self.took_over {
            // On the accelerator until the car is as fast as it should be.
            if self.holding && what.takeover() == OverrideKind::Accel && s.vx >= s.v_ref {
                self.holding = false;
                return Some(NodeCommand::Release);
            }
            return None;
        }
        match worst {
            Some((d, r)) if r > 1.0 + self.margin => {
                let (since, what) = *self.over_since.get_or_insert((s.t, d));
                if s.t - since >= self.after_s {
                    self.took_over = Some((s.t, what));
                    self.holding = true;
                    return Some(NodeCommand::Override(what.takeover()));
                }
            }
            _ => self.over_since = None,
        }
        None
    }

    /// The rating (1-5) and the words after the trip.
    pub fn rate(
        &self,
        passenger: &SimulatedPassenger,
        config: &StudyConfig,
    ) -> (u8, String, Option<Discomfort>) {
        let worst = self
            .peaks
            .iter()
            .copied()
            .fold(None::<(Discomfort, f64)>, |w, p| match w {
                Some(w) if w.1 >= p.1 => Some(w),
                _ => Some(p),
            });
        let ratio = worst.map_or(0.0, |w| w.1);
        let rating = if self.took_over.is_some() {
            1
        } else {
            config.rating_bounds.rating(ratio)
        };
        let what = self.took_over.map(|t| t.1).or(worst.map(|w| w.0));
        let p = &passenger.phrases;
        let words = match (rating, what) {
            (5, _) | (_, None) => p.fine.clone(),
            (_, Some(d)) => match d {
                Discomfort::Lateral => p.lateral.clone(),
                Discomfort::LateralJerk => p.steering.clone(),
                Discomfort::Braking => p.braking.clone(),
                Discomfort::Acceleration => p.acceleration.clone(),
                Discomfort::Jerk => p.jerk.clone(),
                Discomfort::TooClose => p.too_close.clone(),
                Discomfort::TooSlow => p.too_slow.clone(),
            },
        };
        (rating, words, if rating == 5 { None } else { what })
    }
}
