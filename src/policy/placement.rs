//! Where inside the chosen style's intervals the built-in model puts each
//! parameter (`assets/policy/placement.toml`). A style fixes an interval per
//! parameter; within it, some positions cost the passenger more than others in
//! a given manoeuvre (a stiff steering weight on a straight road buys nothing
//! but jerk from sensor noise). The file gives, per scenario and style, the
//! position each parameter starts from; the words, the weather and the
//! passenger's history then move all six together from there, except that a
//! scenario may name parameters the weather's caution leaves alone
//! (`[weather_holds]`: in the curve the lane hold is a safety margin).

use crate::domain::ScenarioKind;
use std::collections::BTreeMap;

use serde::Deserialize;

use super::{Param, Style};
use crate::assets::{self, AssetError};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlacementFile {
    #[serde(default)]
    scenario: BTreeMap<ScenarioKind, BTreeMap<Style, BTreeMap<String, f64>>>,
    /// Per scenario, the parameters the weather's caution leaves where they are.
    #[serde(default)]
    weather_holds: BTreeMap<ScenarioKind, Vec<String>>,
}

#[derive(Debug, Clone)]
pub struct Placement {
    file: PlacementFile,
}

impl Placement {
    pub fn shipped() -> Result<Placement, AssetError> {
        Placement::parse(assets::PLACEMENT)
    }

    /// Parses and validates a placement file given as (path, text): every
    /// position in [0, 1], known parameter names.
    pub fn parse(asset: (&str, &str)) -> Result<Placement, AssetError> {
        let file: PlacementFile = assets::parse_toml(asset)?;
        let invalid = |message: String| AssetError::Invalid {
            path: asset.0.to_string(),
            message,
        };
        let in_unit = |t: f64| (0.0..=1.0).contains(&t);
        for (scenario, styles) in &file.scenario {
            for (style, params) in styles {
                for (name, t) in params {
                    if Param::from_name(name).is_none() {
                        return Err(invalid(format!(
                            "[scenario.{scenario}.{style}] names no parameter: {name}"
                        )));
                    }
                    if !in_unit(*t) {
                        return Err(invalid(format!(
                            "[scenario.{scenario}.{style}] {name} = {t} is not in [0, 1]"
                        )));
                    }
                }
            }
        }
        for (scenario, names) in &file.weather_holds {
            if let Some(name) = names.iter().find(|n| Param::from_name(n).is_none()) {
                return Err(invalid(format!(
                    "[weather_holds] {scenario} names no parameter: {name}"
                )));
            }
        }
        Ok(Placement { file })
    }

    /// Whether adverse weather leaves `p` where the words put it in `scenario`.
    pub(crate) fn holds_against_weather(&self, scenario: Option<ScenarioKind>, p: Param) -> bool {
        scenario
            .and_then(|s| self.file.weather_holds.get(&s))
            .is_some_and(|names| names.iter().any(|n| n == p.name()))
    }

    /// Where `p` starts inside `style`'s interval in `scenario`; None where
    /// the file says nothing (the parameter stays where the words put it).
    pub(crate) fn anchor(
        &self,
        style: Style,
        scenario: Option<ScenarioKind>,
        p: Param,
    ) -> Option<f64> {
        scenario
            .and_then(|s| self.file.scenario.get(&s))
            .and_then(|styles| styles.get(&style))
            .and_then(|params| params.get(p.name()))
            .copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_file_is_valid_and_silent_where_it_names_nothing() {
        let pl = Placement::shipped().unwrap();
        for style in Style::ALL {
            assert_eq!(pl.anchor(style, None, Param::Kp), None);
        }
        let kd = pl.anchor(
            Style::Aggressive,
            Some(ScenarioKind::Acceleration),
            Param::Kd,
        );
        assert!(kd.is_some_and(|t| (0.0..=1.0).contains(&t)));
        assert!(pl.holds_against_weather(Some(ScenarioKind::LeftTurn), Param::WLat));
        assert!(!pl.holds_against_weather(Some(ScenarioKind::LeftTurn), Param::Kp));
        assert!(!pl.holds_against_weather(None, Param::WLat));
    }

    #[test]
    fn bad_files_are_refused_with_the_reason() {
        let bad = [
            (
                "[scenario.left_turn.aggressive]\nkq = 0.1\n",
                "names no parameter: kq",
            ),
            (
                "[scenario.left_turn.aggressive]\nkp = -0.1\n",
                "not in [0, 1]",
            ),
            (
                "[scenario.left_turn.aggressive]\nkp = 1.4\n",
                "not in [0, 1]",
            ),
            ("[scenario.left_turn.reckless]\nkp = 0.5\n", "reckless"),
            ("[default]\naggressive = 0.4\n", "default"),
            (
                "[weather_holds]\nleft_turn = [\"w_lateral\"]\n",
                "names no parameter: w_lateral",
            ),
        ];
        for (text, why) in bad {
            let e = Placement::parse(("policy/placement.toml", text)).unwrap_err();
            assert!(e.to_string().contains(why), "{e}");
        }
    }
}
