use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{ActionMatrix, Param};
use crate::assets::{self, AssetError};
use crate::domain::{ScenarioKind, Style};

/// A closed interval `[lo, hi]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f64; 2]", into = "[f64; 2]")]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

impl From<[f64; 2]> for Interval {
    fn from([lo, hi]: [f64; 2]) -> Self {
        Interval { lo, hi }
    }
}

impl From<Interval> for [f64; 2] {
    fn from(i: Interval) -> Self {
        [i.lo, i.hi]
    }
}

impl Interval {
    pub fn contains(&self, x: f64) -> bool {
        x >= self.lo && x <= self.hi
    }
    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }
    pub fn mid(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
    /// The point at fraction `t` (0 = lo, 1 = hi).
    pub fn at(&self, t: f64) -> f64 {
        self.lo + t.clamp(0.0, 1.0) * self.width()
    }
}

/// Which end of a parameter's range is the aggressive one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    Higher,
    Lower,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StyleIntervals {
    pub conservative: Interval,
    pub moderate: Interval,
    pub aggressive: Interval,
}

impl StyleIntervals {
    pub fn get(&self, style: Style) -> Interval {
        match style {
            Style::Conservative => self.conservative,
            Style::Moderate => self.moderate,
            Style::Aggressive => self.aggressive,
        }
    }
}

/// One parameter's envelope, default and style intervals, as in `ranges.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParamRange {
    #[serde(default)]
    pub unit: String,
    pub min: f64,
    pub max: f64,
    pub default: f64,
    pub max_step: f64,
    pub aggressive_when: Direction,
    #[serde(flatten)]
    pub styles: StyleIntervals,
    #[serde(default)]
    pub scenario: BTreeMap<ScenarioKind, StyleIntervals>,
}

impl ParamRange {
    pub fn global(&self) -> Interval {
        Interval {
            lo: self.min,
            hi: self.max,
        }
    }

    /// The style's interval, with the scenario's override when there is one.
    pub fn style(&self, style: Style, scenario: Option<ScenarioKind>) -> Interval {
        scenario
            .and_then(|s| self.scenario.get(&s))
            .unwrap_or(&self.styles)
            .get(style)
    }

    /// Position of `x` in the envelope oriented so that 0 is the most
    /// conservative end and 1 the most aggressive.
    pub(crate) fn aggressiveness(&self, x: f64) -> f64 {
        let t = ((x - self.min) / (self.max - self.min)).clamp(0.0, 1.0);
        match self.aggressive_when {
            Direction::Higher => t,
            Direction::Lower => 1.0 - t,
        }
    }

    fn validate(&self, name: &str) -> Result<(), String> {
        let finite = [self.min, self.max, self.default, self.max_step];
        if finite.iter().any(|v| !v.is_finite()) {
            return Err(format!("{name}: every number must be finite"));
        }
        if self.min >= self.max {
            return Err(format!(
                "{name}: min {} must be below max {}",
                self.min, self.max
            ));
        }
        if !self.global().contains(self.default) {
            return Err(format!(
                "{name}: default {} outside [{}, {}]",
                self.default, self.min, self.max
            ));
        }
        if self.max_step <= 0.0 {
            return Err(format!("{name}: max_step must be positive"));
        }
        let limit = 0.4 * (self.max - self.min) + 1e-12;
        let sets = std::iter::once(("", &self.styles))
            .chain(self.scenario.iter().map(|(k, v)| (k.name(), v)));
        for (scenario, set) in sets {
            let at = if scenario.is_empty() {
                String::new()
            } else {
                format!(" (scenario {scenario})")
            };
            let ordered: Vec<Interval> = match self.aggressive_when {
                Direction::Higher => vec![set.conservative, set.moderate, set.aggressive],
                Direction::Lower => vec![set.aggressive, set.moderate, set.conservative],
            };
            for (style, iv) in Style::ALL.iter().map(|s| (*s, set.get(*s))) {
                if !(iv.lo.is_finite() && iv.hi.is_finite() && iv.lo <= iv.hi) {
                    return Err(format!(
                        "{name}{at}: {style} interval [{}, {}] is not a valid interval",
                        iv.lo, iv.hi
                    ));
                }
                if iv.lo < self.min || iv.hi > self.max {
                    return Err(format!("{name}{at}: {style} interval leaves the envelope"));
                }
                if iv.width() > limit {
                    return Err(format!(
                        "{name}{at}: {style} interval is wider than 40 % of the envelope"
                    ));
                }
            }
            if ordered.windows(2).any(|w| w[0].hi >= w[1].lo) {
                return Err(format!(
                    "{name}{at}: style intervals must be disjoint and ordered"
                ));
            }
        }
        Ok(())
    }
}

/// All six parameters' ranges.
#[derive(Debug, Clone, PartialEq)]
pub struct Ranges {
    params: [ParamRange; 6],
}

impl Ranges {
    /// The shipped `assets/policy/ranges.toml`.
    pub fn shipped() -> Result<Ranges, AssetError> {
        Ranges::parse(assets::RANGES)
    }

    /// Parses and validates a ranges file given as (path, text).
    pub fn parse(asset: (&str, &str)) -> Result<Ranges, AssetError> {
        let mut table: BTreeMap<String, ParamRange> = assets::parse_toml(asset)?;
        let invalid = |message: String| AssetError::Invalid {
            path: asset.0.to_string(),
            message,
        };
        let mut take = |p: Param| {
            table
                .remove(p.name())
                .ok_or_else(|| invalid(format!("missing parameter table [{}]", p.name())))
        };
        let params = [
            take(Param::Kp)?,
            take(Param::Ki)?,
            take(Param::Kd)?,
            take(Param::WLat)?,
            take(Param::WHeading)?,
            take(Param::WSteer)?,
        ];
        if let Some(extra) = table.keys().next() {
            return Err(invalid(format!("unknown parameter table [{extra}]")));
        }
        for p in Param::ALL {
            params[p as usize].validate(p.name()).map_err(invalid)?;
        }
        Ok(Ranges { params })
    }

    pub fn param(&self, p: Param) -> &ParamRange {
        &self.params[p as usize]
    }

    /// The baseline system's matrix (every parameter at its default).
    pub fn default_matrix(&self) -> ActionMatrix {
        ActionMatrix::from_fn(|p| self.param(p).default)
    }

    /// The matrix at fraction `t` inside every parameter's style interval,
    /// where `t` = 0 is the conservative end of each interval and 1 the aggressive end.
    pub fn style_matrix(
        &self,
        style: Style,
        scenario: Option<ScenarioKind>,
        t: f64,
    ) -> ActionMatrix {
        self.style_matrix_with(style, scenario, |_| t)
    }

    /// As `style_matrix`, with each parameter at its own fraction `t(p)`.
    pub(crate) fn style_matrix_with(
        &self,
        style: Style,
        scenario: Option<ScenarioKind>,
        t: impl Fn(Param) -> f64,
    ) -> ActionMatrix {
        ActionMatrix::from_fn(|p| {
            let r = self.param(p);
            let iv = r.style(style, scenario);
            match r.aggressive_when {
                Direction::Higher => iv.at(t(p)),
                Direction::Lower => iv.at(1.0 - t(p)),
            }
        })
    }

    /// Mean aggressiveness of a matrix over the six parameters, in [0, 1].
    pub(crate) fn aggressiveness(&self, m: &ActionMatrix) -> f64 {
        Param::ALL
            .iter()
            .map(|&p| self.param(p).aggressiveness(m.get(p)))
            .sum::<f64>()
            / 6.0
    }

    /// How many of the six parameters lie inside the style's interval.
    pub(crate) fn params_inside(
        &self,
        m: &ActionMatrix,
        style: Style,
        scenario: Option<ScenarioKind>,
    ) -> usize {
        Param::ALL
            .iter()
            .filter(|&&p| self.param(p).style(style, scenario).contains(m.get(p)))
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_ranges_load_and_obey_the_rules() {
        let r = Ranges::shipped().expect("shipped ranges are valid");
        // Autoware anchors the issue names.
        assert_eq!(r.param(Param::Kp).default, 1.0);
        assert_eq!(r.param(Param::Ki).default, 0.1);
        assert_eq!(r.param(Param::Kd).default, 0.0);
        assert_eq!(r.param(Param::WLat).default, 1.0);
        assert_eq!(r.param(Param::WSteer).default, 1.0);
        for p in Param::ALL {
            let pr = r.param(p);
            for s in Style::ALL {
                assert!(
                    pr.style(s, None).width() <= 0.4 * (pr.max - pr.min) + 1e-12,
                    "{p} {s}"
                );
            }
        }
    }

    #[test]
    fn style_intervals_are_ordered_by_aggressiveness() {
        let r = Ranges::shipped().unwrap();
        for scenario in [
            None,
            Some(ScenarioKind::Acceleration),
            Some(ScenarioKind::LaneChange),
            Some(ScenarioKind::LeftTurn),
        ] {
            for p in Param::ALL {
                let pr = r.param(p);
                let a = |s| pr.aggressiveness(pr.style(s, scenario).mid());
                assert!(a(Style::Conservative) < a(Style::Moderate), "{p}");
                assert!(a(Style::Moderate) < a(Style::Aggressive), "{p}");
            }
            let c = r.style_matrix(Style::Conservative, scenario, 0.5);
            let m = r.style_matrix(Style::Moderate, scenario, 0.5);
            let g = r.style_matrix(Style::Aggressive, scenario, 0.5);
            assert!(r.aggressiveness(&c) < r.aggressiveness(&m));
            assert!(r.aggressiveness(&m) < r.aggressiveness(&g));
            assert_eq!(r.params_inside(&c, Style::Conservative, scenario), 6);
            assert_eq!(r.params_inside(&g, Style::Aggressive, scenario), 6);
        }
    }

    #[test]
    fn scenario_override_is_used_only_for_its_scenario() {
        let r = Ranges::shipped().unwrap();
        let w = r.param(Param::WLat);
        assert_eq!(
            w.style(Style::Conservative, Some(ScenarioKind::LaneChange)),
            Interval { lo: 0.1, hi: 0.5 }
        );
        assert_eq!(
            w.style(Style::Conservative, Some(ScenarioKind::LeftTurn)),
            Interval { lo: 0.6, hi: 0.9 }
        );
        assert_eq!(
            w.style(Style::Conservative, Some(ScenarioKind::Acceleration)),
            Interval { lo: 0.1, hi: 0.6 }
        );
        assert_eq!(
            w.style(Style::Conservative, None),
            Interval { lo: 0.1, hi: 0.6 }
        );
    }

    fn with_kp(body: &str) -> String {
        let shipped = assets::RANGES.1;
        let start = shipped.find("[kp]").unwrap();
        let end = shipped.find("[ki]").unwrap();
        format!("{}[kp]\n{body}\n{}", &shipped[..start], &shipped[end..])
    }

    #[test]
    fn rejects_overlapping_wide_or_missing_entries() {
        let overlap = with_kp(
            "min = 0.1\nmax = 3.0\ndefault = 1.0\nmax_step = 1.0\naggressive_when = \"higher\"\nconservative = [0.3, 0.9]\nmoderate = [0.8, 1.3]\naggressive = [1.5, 2.5]",
        );
        let err = Ranges::parse(("t.toml", &overlap)).unwrap_err().to_string();
        assert!(err.contains("disjoint"), "{err}");
        let wide = with_kp(
            "min = 0.1\nmax = 3.0\ndefault = 1.0\nmax_step = 1.0\naggressive_when = \"higher\"\nconservative = [0.1, 0.7]\nmoderate = [0.8, 1.3]\naggressive = [1.4, 2.9]",
        );
        let err = Ranges::parse(("t.toml", &wide)).unwrap_err().to_string();
        assert!(err.contains("40 %"), "{err}");
        let default_out = with_kp(
            "min = 0.1\nmax = 3.0\ndefault = 4.0\nmax_step = 1.0\naggressive_when = \"higher\"\nconservative = [0.3, 0.7]\nmoderate = [0.8, 1.3]\naggressive = [1.5, 2.5]",
        );
        assert!(Ranges::parse(("t.toml", &default_out)).is_err());
        let missing = assets::RANGES.1.replace("[kd]", "[kd_renamed]");
        let err = Ranges::parse(("t.toml", &missing)).unwrap_err().to_string();
        assert!(err.contains("kd"), "{err}");
    }
}
