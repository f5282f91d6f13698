//! Scene understanding: a camera frame becomes a `SceneDescription` (weather,
//! light, road surface, visibility, a sentence). The built-in analyser works
//! from image statistics and needs no model file; `synth` draws the synthetic
//! road frames shipped under `assets/scenes/` and used by the tests.

mod analyse;
mod reading;
pub mod synth;

pub use analyse::{Features, SceneError, analyse, load_frame};

use serde::{Deserialize, Serialize};

use crate::domain::Weather;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Light {
    Day,
    Dusk,
    Night,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoadSurface {
    Dry,
    Wet,
    Snow,
}

impl RoadSurface {
    /// The surface a weather leaves: snow covers, rain and fog wet.
    pub fn of(weather: Weather) -> RoadSurface {
        match weather {
            Weather::Snow => RoadSurface::Snow,
            Weather::Rain | Weather::Fog => RoadSurface::Wet,
            Weather::Sunny | Weather::Night => RoadSurface::Dry,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneDescription {
    pub weather: Weather,
    pub light: Light,
    pub road: RoadSurface,
    /// Estimated visibility, m.
    pub visibility_m: f64,
    pub text: String,
}

impl SceneDescription {
    /// The description when only the weather is known (no camera frame).
    pub fn from_weather(weather: Weather) -> SceneDescription {
        let light = match weather {
            Weather::Night => Light::Night,
            _ => Light::Day,
        };
        let visibility_m = reading::shipped_reading().visibility_m(weather, None);
        SceneDescription::new(weather, light, RoadSurface::of(weather), visibility_m)
    }

    pub fn new(
        weather: Weather,
        light: Light,
        road: RoadSurface,
        visibility_m: f64,
    ) -> SceneDescription {
        let sky = match weather {
            Weather::Sunny => "clear sky",
            Weather::Rain => "rain",
            Weather::Fog => "fog",
            Weather::Snow => "snow",
            Weather::Night => "dark",
        };
        let light_text = match light {
            Light::Day => "daylight",
            Light::Dusk => "dusk",
            Light::Night => "night",
        };
        let road_text = match road {
            RoadSurface::Dry => "dry road",
            RoadSurface::Wet => "wet road",
            RoadSurface::Snow => "snow-covered road",
        };
        let vis = if visibility_m < 100.0 {
            format!("visibility reduced to about {visibility_m:.0} m")
        } else {
            "good visibility".to_string()
        };
        SceneDescription {
            weather,
            light,
            road,
            visibility_m,
            text: format!("{sky}, {light_text}, {road_text}, {vis}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::synth::{DrawStyle, render};
    use super::*;
    use crate::domain::ScenarioKind;

    fn accuracy(style: DrawStyle, seeds: std::ops::Range<u64>, w: u32, h: u32) -> f64 {
        let (mut right, mut total) = (0, 0);
        for seed in seeds {
            for scenario in ScenarioKind::ALL {
                for weather in Weather::ALL {
                    let img = render(scenario, weather, style, seed, w, h);
                    let (d, f) = analyse(&img);
                    if d.weather == weather {
                        right += 1;
                    } else {
                        eprintln!("{style:?} {scenario} {weather} -> {:?} {f:?}", d.weather);
                    }
                    total += 1;
                }
            }
        }
        right as f64 / total as f64
    }

    #[test]
    fn classifies_the_shipped_style() {
        let a = accuracy(DrawStyle::Shipped, 1..4, 320, 180);
        assert!(a >= 0.95, "accuracy {a}");
    }

    #[test]
    fn classifies_held_out_frames_of_another_style_seed_and_size() {
        let a = accuracy(DrawStyle::HeldOut, 100..104, 400, 300);
        assert!(a >= 0.9, "held-out accuracy {a}");
    }
}
