//! The paper's three driving scenarios, by name (their geometry is in
//! `sim::Scenario`, loaded from assets/scenarios/).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioKind {
    Acceleration,
    LaneChange,
    LeftTurn,
}

impl ScenarioKind {
    /// In the paper's order.
    pub const ALL: [ScenarioKind; 3] = [
        ScenarioKind::Acceleration,
        ScenarioKind::LaneChange,
        ScenarioKind::LeftTurn,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::Acceleration => "acceleration",
            ScenarioKind::LaneChange => "lane_change",
            ScenarioKind::LeftTurn => "left_turn",
        }
    }

    /// Position in `ALL` (the order of the assets and of one-hot features).
    pub fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for ScenarioKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is none of the three scenarios.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown scenario '{0}' (expected acceleration, lane_change or left_turn)")]
pub struct UnknownScenario(pub String);

impl FromStr for ScenarioKind {
    type Err = UnknownScenario;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.trim().to_ascii_lowercase().replace('-', "_");
        ScenarioKind::ALL
            .into_iter()
            .find(|k| k.name() == key)
            .ok_or_else(|| UnknownScenario(s.trim().to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_say_what_is_known() {
        for k in ScenarioKind::ALL {
            assert_eq!(k.name().parse::<ScenarioKind>(), Ok(k));
            assert_eq!(ScenarioKind::ALL[k.index()], k);
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.name()));
        }
        assert_eq!("Left-Turn".parse(), Ok(ScenarioKind::LeftTurn));
        let e = "roundabout".parse::<ScenarioKind>().unwrap_err();
        assert!(e.to_string().contains("lane_change"), "{e}");
    }
}
