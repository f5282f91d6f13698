//! The camera the co-pilot looks through: a still picture, the simulated
//! car's camera, or none.

use std::collections::BTreeMap;
use std::sync::Arc;

use image::RgbImage;

use crate::control::RoadEstimate;
use crate::domain::ScenarioKind;
use crate::scene::synth::{DrawStyle, render};
use crate::scene::{SceneDescription, analyse};
use crate::sim::Weather;

/// The simulated camera's frames for every scenario × weather, rendered once
/// (320×180, the shipped drawing style, seed 1).
pub struct FrameSet {
    frames: BTreeMap<(ScenarioKind, Weather), RgbImage>,
}

impl FrameSet {
    pub fn synthetic() -> FrameSet {
        let mut frames = BTreeMap::new();
        for s in ScenarioKind::ALL {
            for w in Weather::ALL {
                frames.insert((s, w), render(s, w, DrawStyle::Shipped, 1, 320, 180));
            }
        }
        FrameSet { frames }
    }

    pub fn get(&self, scenario: ScenarioKind, weather: Weather) -> Option<&RgbImage> {
        self.frames.get(&(scenario, weather))
    }
}

/// Where the decision's frame V comes from.
#[derive(Clone, Default)]
pub enum Camera {
    /// No camera: the scene is only what the weather hint says, else clear.
    #[default]
    None,
    /// One picture, whatever the world does (`ask --image`, a test).
    Still(Arc<RgbImage>),
    /// The simulated car's camera: what the scenario looks like in the
    /// world's weather. The analyser still has to read it.
    Simulated(Arc<FrameSet>),
}

/// The scenario a simulated camera draws when the request names none: the
/// straight road.
const DEFAULT_SCENARIO: ScenarioKind = ScenarioKind::Acceleration;

impl Camera {
    pub fn simulated() -> Camera {
        Camera::Simulated(Arc::new(FrameSet::synthetic()))
    }

    /// The frame the car sees now at `at`.
    pub fn frame(&self, at: &Situation) -> Option<&RgbImage> {
        match self {
            Camera::None => None,
            Camera::Still(img) => Some(img),
            Camera::Simulated(frames) => frames.get(
                at.scenario.unwrap_or(DEFAULT_SCENARIO),
                at.weather.unwrap_or(Weather::Sunny),
            ),
        }
    }

    /// The scene as the car understands it at `at`: the frame read by the
    /// analyser when there is one (true), else what the weather implies.
    pub fn read(&self, at: &Situation) -> (SceneDescription, bool) {
        match self.frame(at) {
            Some(frame) => (analyse(frame).0, true),
            None => (
                SceneDescription::from_weather(at.weather.unwrap_or(Weather::Sunny)),
                false,
            ),
        }
    }

    /// The planner's road inputs as this camera's reading at `at` implies.
    pub fn road(&self, at: &Situation) -> RoadEstimate {
        self.read(at).0.road()
    }
}

/// Where the car is when a request comes: the scenario being driven and the
/// world's weather (which only a simulated camera uses, to draw the frame).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Situation {
    pub scenario: Option<ScenarioKind>,
    pub weather: Option<Weather>,
}

impl Situation {
    pub fn new(scenario: Option<ScenarioKind>, weather: Option<Weather>) -> Situation {
        Situation { scenario, weather }
    }
}
