//! The paper's three driving styles.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A passenger's driving style, the paper's three classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    Conservative,
    Moderate,
    Aggressive,
}

impl Style {
    pub const ALL: [Style; 3] = [Style::Conservative, Style::Moderate, Style::Aggressive];

    /// The style's place in `ALL`: 0 conservative, 1 moderate, 2 aggressive.
    pub fn index(self) -> usize {
        match self {
            Style::Conservative => 0,
            Style::Moderate => 1,
            Style::Aggressive => 2,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Style::Conservative => "conservative",
            Style::Moderate => "moderate",
            Style::Aggressive => "aggressive",
        }
    }
}

impl fmt::Display for Style {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Style {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Style::ALL
            .into_iter()
            .find(|st| st.name() == s.trim().to_ascii_lowercase())
            .ok_or_else(|| {
                format!("unknown style '{s}' (expected conservative, moderate or aggressive)")
            })
    }
}
