//! The driving score S = Σ w_k S_k over the ten metrics, each metric scored
//! relative to the baseline matrix in the same scenario and weather.

use std::collections::BTreeMap;

use serde::Deserialize;

use super::{Metric, TripMetrics};
use crate::assets::{self, AssetError};
use crate::domain::ScenarioKind;
use crate::policy::Param;
use crate::sim::TripEnd;

#[derive(Debug, Clone, Deserialize)]
pub struct ScoreWeights {
    pub ttc_threshold_s: f64,
    pub ttc_cap_s: f64,
    pub latency_budget_ms: f64,
    scale: BTreeMap<String, f64>,
    weights: BTreeMap<ScenarioKind, BTreeMap<String, f64>>,
    alignment_weights: BTreeMap<String, f64>,
    pub conservative_margin: f64,
}

impl ScoreWeights {
    pub fn shipped() -> Result<ScoreWeights, AssetError> {
        let w: ScoreWeights = assets::parse_toml(assets::EVAL_WEIGHTS)?;
        let bad = |m: String| AssetError::Invalid {
            path: assets::EVAL_WEIGHTS.0.into(),
            message: m,
        };
        for (scenario, set) in &w.weights {
            for m in Metric::ALL {
                if !set.contains_key(m.name()) {
                    return Err(bad(format!("[weights.{scenario}] lacks {}", m.name())));
                }
            }
            let sum: f64 = set.values().sum();
            if (sum - 1.0).abs() > 1e-6 {
                return Err(bad(format!("[weights.{scenario}] sums to {sum}, not 1")));
            }
        }
        for m in Metric::ALL.iter().filter(|m| **m != Metric::Latency) {
            if !w.scale.get(m.name()).is_some_and(|s| *s > 0.0) {
                return Err(bad(format!("[scale] needs a positive {}", m.name())));
            }
        }
        for p in Param::ALL {
            if !w.alignment_weights.get(p.name()).is_some_and(|v| *v >= 0.0) {
                return Err(bad(format!("[alignment_weights] needs {}", p.name())));
            }
        }
        Ok(w)
    }

    pub(crate) fn alignment_weight(&self, p: Param) -> f64 {
        self.alignment_weights.get(p.name()).copied().unwrap_or(0.0)
    }

    /// The metric weight in a scenario; scenarios without their own table weigh
    /// all ten metrics equally.
    pub fn weight(&self, scenario: ScenarioKind, m: Metric) -> f64 {
        self.weights
            .get(&scenario)
            .and_then(|set| set.get(m.name()).copied())
            .unwrap_or(1.0 / Metric::ALL.len() as f64)
    }

    fn scale(&self, m: Metric) -> f64 {
        self.scale.get(m.name()).copied().unwrap_or(1.0)
    }

    /// Score of one metric against the baseline's value, 0..=200 (baseline = 100).
    pub(crate) fn metric_score(
        &self,
        m: Metric,
        value: &TripMetrics,
        baseline: &TripMetrics,
    ) -> f64 {
        let relative = |x: f64, b: f64, higher_better: bool| {
            let d = if higher_better { x - b } else { b - x };
            (100.0 + 100.0 * d / b.abs().max(self.scale(m))).clamp(0.0, 200.0)
        };
        match m {
            Metric::MinTtc => {
                let cap = |t: Option<f64>| t.unwrap_or(self.ttc_cap_s).min(self.ttc_cap_s);
                let (x, b) = (cap(value.min_ttc), cap(baseline.min_ttc));
                if x < self.ttc_threshold_s {
                    0.0
                } else {
                    relative(x, b, true)
                }
            }
            Metric::Latency => {
                let ms = value.latency_ms.unwrap_or(0.0);
                let budget = self.latency_budget_ms;
                (100.0 * (2.0 - ms / budget)).clamp(0.0, 100.0)
            }
            _ => {
                let (x, b) = (value.get(m).unwrap_or(0.0), baseline.get(m).unwrap_or(0.0));
                relative(x, b, false)
            }
        }
    }
}

/// S = Σ w_k S_k. A trip that collided or left the road scores 0.
pub fn driving_score(
    w: &ScoreWeights,
    scenario: ScenarioKind,
    value: &TripMetrics,
    baseline: &TripMetrics,
) -> f64 {
    if matches!(value.end, TripEnd::Collision | TripEnd::OffRoad) {
        return 0.0;
    }
    Metric::ALL
        .iter()
        .map(|&m| w.weight(scenario, m) * w.metric_score(m, value, baseline))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics() -> TripMetrics {
        TripMetrics {
            min_ttc: Some(4.0),
            sv_x: 10.0,
            sv_y: 0.02,
            mean_abs_ax: 1.0,
            mean_abs_jx: 2.0,
            mean_abs_ay: 0.5,
            mean_abs_jy: 1.0,
            trip_time: 20.0,
            max_lateral_error: 0.2,
            latency_ms: None,
            end: TripEnd::Completed,
        }
    }

    #[test]
    fn baseline_scores_one_hundred_in_every_scenario() {
        let w = ScoreWeights::shipped().unwrap();
        let b = metrics();
        for s in ScenarioKind::ALL {
            assert!((driving_score(&w, s, &b, &b) - 100.0).abs() < 1e-9);
        }
    }

    #[test]
    fn relative_scores_follow_the_documented_formula() {
        let w = ScoreWeights::shipped().unwrap();
        let b = metrics();
        let mut x = metrics();
        x.mean_abs_jx = 1.0; // half the baseline's jerk: +50
        assert!((w.metric_score(Metric::MeanAbsJx, &x, &b) - 150.0).abs() < 1e-9);
        x.sv_y = 0.025; // below the scale: relative to max(b, scale) = 0.02
        assert!((w.metric_score(Metric::SvY, &x, &b) - 75.0).abs() < 1e-9);
        x.min_ttc = Some(1.0); // below the 1.5 s threshold
        assert_eq!(w.metric_score(Metric::MinTtc, &x, &b), 0.0);
        x.min_ttc = None; // never closing: capped at 10 s
        assert_eq!(w.metric_score(Metric::MinTtc, &x, &b), 200.0);
        x.latency_ms = Some(1500.0);
        assert!((w.metric_score(Metric::Latency, &x, &b) - 50.0).abs() < 1e-9);
        x.end = TripEnd::Collision;
        assert_eq!(driving_score(&w, ScenarioKind::Acceleration, &x, &b), 0.0);
    }
}
