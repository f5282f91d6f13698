//! From a scene reading to the planner's road inputs (visibility, friction):
//! the numbers live in `assets/scene/reading.toml`.

use std::sync::LazyLock;

use serde::Deserialize;

use super::{RoadSurface, SceneDescription};
use crate::assets::{self, AssetError};
use crate::control::RoadEstimate;
use crate::domain::Weather;

#[derive(Debug, Clone, Deserialize)]
struct Visibility {
    sunny: f64,
    rain: f64,
    snow: f64,
    night: f64,
}

#[derive(Debug, Clone, Deserialize)]
struct Fog {
    metres_per_contrast: f64,
    min_m: f64,
    max_m: f64,
}

#[derive(Debug, Clone, Deserialize)]
struct Friction {
    dry: f64,
    wet: f64,
    snow: f64,
}

/// The table of `assets/scene/reading.toml`.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct SceneReading {
    visibility_m: Visibility,
    fog: Fog,
    friction: Friction,
}

impl SceneReading {
    pub fn shipped() -> Result<SceneReading, AssetError> {
        let r: SceneReading = assets::parse_toml(assets::SCENE_READING)?;
        let all = [
            r.visibility_m.sunny,
            r.visibility_m.rain,
            r.visibility_m.snow,
            r.visibility_m.night,
            r.fog.metres_per_contrast,
            r.fog.min_m,
            r.fog.max_m,
        ];
        let grip = [r.friction.dry, r.friction.wet, r.friction.snow];
        let positive = all.iter().all(|v| *v > 0.0);
        let plausible = grip.iter().all(|g| *g > 0.0 && *g <= 1.5);
        if !positive || !plausible {
            return Err(AssetError::Invalid {
                path: assets::SCENE_READING.0.into(),
                message: "visibilities must be positive and friction in (0, 1.5]".into(),
            });
        }
        Ok(r)
    }

    /// Visibility for a weather read from a frame; fog is measured from the
    /// frame's contrast (None: no frame, the fog threshold is assumed).
    pub fn visibility_m(&self, weather: Weather, contrast: Option<f64>) -> f64 {
        match weather {
            Weather::Sunny => self.visibility_m.sunny,
            Weather::Rain => self.visibility_m.rain,
            Weather::Snow => self.visibility_m.snow,
            Weather::Night => self.visibility_m.night,
            Weather::Fog => {
                let f = &self.fog;
                (contrast.unwrap_or(FOG_CONTRAST) * f.metres_per_contrast).clamp(f.min_m, f.max_m)
            }
        }
    }

    pub fn friction(&self, road: RoadSurface) -> f64 {
        match road {
            RoadSurface::Dry => self.friction.dry,
            RoadSurface::Wet => self.friction.wet,
            RoadSurface::Snow => self.friction.snow,
        }
    }
}

/// The contrast below which the analyser calls a frame fog (see `classify`).
pub(crate) const FOG_CONTRAST: f64 = 0.09;

/// The shipped table, parsed once. It is compiled into the binary and a test
/// parses it, so failing here is a build defect, not an input error.
pub(crate) fn shipped_reading() -> &'static SceneReading {
    static READING: LazyLock<SceneReading> = LazyLock::new(|| {
        SceneReading::shipped().expect("assets/scene/reading.toml is compiled in and tested")
    });
    &READING
}

impl SceneDescription {
    /// The planner's road inputs as this reading implies them.
    pub fn road(&self) -> RoadEstimate {
        RoadEstimate {
            visibility_m: self.visibility_m,
            friction: shipped_reading().friction(self.road),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_table_parses_and_orders_grip() {
        let r = SceneReading::shipped().expect("parses");
        assert!(r.friction(RoadSurface::Dry) > r.friction(RoadSurface::Wet));
        assert!(r.friction(RoadSurface::Wet) > r.friction(RoadSurface::Snow));
        // Thick fog is seen shorter than thin fog, within the clamp.
        assert!(
            r.visibility_m(Weather::Fog, Some(0.03)) < r.visibility_m(Weather::Fog, Some(0.08))
        );
        assert_eq!(r.visibility_m(Weather::Fog, Some(0.0)), 20.0);
    }

    #[test]
    fn a_snowy_reading_makes_the_planner_assume_less_grip() {
        let snow = SceneDescription::from_weather(Weather::Snow).road();
        let dry = SceneDescription::from_weather(Weather::Sunny).road();
        assert!(snow.friction < dry.friction);
        assert!(snow.visibility_m < dry.visibility_m);
    }
}
