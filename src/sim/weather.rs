use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::assets::{self, AssetError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Weather {
    Sunny,
    Rain,
    Fog,
    Snow,
    Night,
}

impl Weather {
    pub const ALL: [Weather; 5] = [
        Weather::Sunny,
        Weather::Rain,
        Weather::Fog,
        Weather::Snow,
        Weather::Night,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Weather::Sunny => "sunny",
            Weather::Rain => "rain",
            Weather::Fog => "fog",
            Weather::Snow => "snow",
            Weather::Night => "night",
        }
    }

    pub fn is_adverse(self) -> bool {
        self != Weather::Sunny
    }
}

impl fmt::Display for Weather {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Weather {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim().to_ascii_lowercase();
        Weather::ALL
            .into_iter()
            .find(|w| w.name() == s)
            .ok_or_else(|| {
                format!("unknown weather '{s}' (expected sunny, rain, fog, snow or night)")
            })
    }
}

/// What a weather does to the physics and to sensing.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct WeatherEffects {
    pub friction: f64,
    pub visibility_m: f64,
    pub speed_noise_mps: f64,
    pub lateral_noise_m: f64,
    pub heading_noise_rad: f64,
    pub gap_noise_m: f64,
}

#[derive(Debug, Clone)]
pub struct WeatherTable {
    table: BTreeMap<Weather, WeatherEffects>,
}

impl WeatherTable {
    pub fn shipped() -> Result<WeatherTable, AssetError> {
        let table: BTreeMap<Weather, WeatherEffects> = assets::parse_toml(assets::WEATHER)?;
        for w in Weather::ALL {
            let e = table.get(&w).ok_or_else(|| AssetError::Invalid {
                path: assets::WEATHER.0.into(),
                message: format!("missing [{w}]"),
            })?;
            if !(e.friction > 0.0 && e.friction <= 1.5 && e.visibility_m > 0.0) {
                return Err(AssetError::Invalid {
                    path: assets::WEATHER.0.into(),
                    message: format!("[{w}]: friction must be in (0, 1.5] and visibility positive"),
                });
            }
        }
        Ok(WeatherTable { table })
    }

    pub fn get(&self, w: Weather) -> WeatherEffects {
        // Every weather is present: checked in `shipped`.
        self.table[&w]
    }
}
