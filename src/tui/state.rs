//! Everything the screen shows, as one plain snapshot: the tasks update it,
//! the renderer draws it at a fixed rate and never waits on anything.

use std::collections::VecDeque;

use crate::domain::ScenarioKind;
use crate::memory::{MemoryEntry, Retrieved};
use crate::policy::{ActionMatrix, Clamp, Param, Style};
use crate::vehicle::{Takeover, Telemetry};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    Passenger,
    Monitor,
    Memory,
}

impl View {
    pub fn next(self) -> View {
        match self {
            View::Passenger => View::Monitor,
            View::Monitor => View::Memory,
            View::Memory => View::Passenger,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum TripPhase {
    /// Waiting for the vehicle to report ready and engage.
    Starting,
    Driving,
    /// The trip is over (route done, takeover, stop); the rating dialog is up.
    Ended {
        why: String,
    },
    /// Rated (or skipped); `n` starts the next trip.
    Done,
}

/// One of the six numbers as shown: value, the style band it falls in, and
/// how it moved from the matrix before.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamShown {
    pub param: Param,
    pub value: f64,
    pub band: Option<Style>,
    pub delta: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MatrixShown {
    pub matrix: ActionMatrix,
    pub style: Option<Style>,
    pub params: Vec<ParamShown>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct RatingDialog {
    pub rating: Option<u8>,
    pub words: String,
    /// The words came from push-to-talk, so a digit now is the stars.
    pub words_heard: bool,
}

/// A rolling series for a chart: (time s, value).
#[derive(Debug, Clone, Default)]
pub struct Series {
    pub points: VecDeque<(f64, f64)>,
}

/// How much history the live charts keep, s (our choice: one scenario's
/// worth of a turn, enough to see a manoeuvre whole).
pub(crate) const CHART_WINDOW_S: f64 = 20.0;

impl Series {
    pub fn push(&mut self, t: f64, v: f64) {
        if self.points.back().is_some_and(|(pt, _)| *pt >= t) {
            return;
        }
        self.points.push_back((t, v));
        while self
            .points
            .front()
            .is_some_and(|(pt, _)| t - *pt > CHART_WINDOW_S)
        {
            self.points.pop_front();
        }
    }

    pub fn bounds(&self) -> (f64, f64) {
        let (lo, hi) = self
            .points
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), (_, v)| {
                (l.min(*v), h.max(*v))
            });
        if lo > hi {
            (-1.0, 1.0)
        } else if (hi - lo) < 1e-6 {
            (lo - 1.0, hi + 1.0)
        } else {
            (lo, hi)
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Charts {
    pub speed: Series,
    pub accel: Series,
    pub steer: Series,
    pub lateral_error: Series,
}

#[derive(Debug, Clone)]
pub struct AppState {
    pub passenger: String,
    pub passenger_display: String,
    pub scenario: ScenarioKind,
    pub weather: String,
    pub link: String,
    pub model: String,
    pub view: View,
    pub help: bool,
    pub color: bool,
    /// What the app is doing right now, always shown.
    pub status: String,
    pub input: String,
    pub heard: Option<String>,
    pub speech: String,
    pub level: f32,
    pub thinking: bool,
    pub reasoning: String,
    pub scene: String,
    pub matrix: MatrixShown,
    pub clamps: Vec<Clamp>,
    pub telemetry: Telemetry,
    pub charts: Charts,
    pub takeovers: Vec<Takeover>,
    pub trip: TripPhase,
    pub trip_number: u32,
    pub rating: Option<RatingDialog>,
    pub memory_recent: Vec<MemoryEntry>,
    pub retrieved: Vec<Retrieved>,
    pub errors: Vec<String>,
    /// Frames actually drawn in the last second.
    pub fps: f64,
}

impl AppState {
    pub fn new(
        passenger: &str,
        display: &str,
        scenario: ScenarioKind,
        matrix: MatrixShown,
    ) -> AppState {
        AppState {
            passenger: passenger.to_string(),
            passenger_display: display.to_string(),
            scenario,
            weather: "sunny".into(),
            link: "sim".into(),
            model: "builtin".into(),
            view: View::Passenger,
            help: false,
            color: true,
            status: "starting".into(),
            input: String::new(),
            heard: None,
            speech: "no speech model: type your request".into(),
            level: 0.0,
            thinking: false,
            reasoning: String::new(),
            scene: String::new(),
            matrix,
            clamps: vec![],
            telemetry: Telemetry::default(),
            charts: Charts::default(),
            takeovers: vec![],
            trip: TripPhase::Starting,
            trip_number: 1,
            rating: None,
            memory_recent: vec![],
            retrieved: vec![],
            errors: vec![],
            fps: 0.0,
        }
    }

    /// Takes a loop snapshot into the charts.
    pub fn absorb(&mut self, t: Telemetry) {
        if t.engaged {
            self.charts.speed.push(t.t, t.speed_mps * 3.6);
            self.charts.accel.push(t.t, t.accel_cmd);
            self.charts.steer.push(t.t, t.steer_rad.to_degrees());
            self.charts.lateral_error.push(t.t, t.lateral_error_m);
        }
        self.telemetry = t;
    }

    /// What the model has written so far of the decision it is making: shown
    /// in the reasoning panel until the decision itself replaces it.
    pub fn show_partial(&mut self, so_far: &str) {
        if self.thinking {
            self.reasoning = so_far.to_string();
        }
    }

    /// Keeps the last few errors for the status area.
    pub fn error(&mut self, e: impl Into<String>) {
        let e = e.into();
        tracing::warn!("{e}");
        self.status = format!("error: {e}");
        self.errors.push(e);
        if self.errors.len() > 5 {
            self.errors.remove(0);
        }
    }
}
