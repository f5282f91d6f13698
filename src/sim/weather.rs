use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::assets::{self, AssetError};
use crate::domain::Weather;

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
