//! `eval alignment`: every instruction of a set through a policy model, scored
//! by command alignment and style hit, overall and per directness level.

use std::collections::BTreeMap;
use std::time::Duration;

use std::sync::Arc;

use serde::Serialize;

use super::{Decided, DrivePolicy, Instruction, ScoreWeights, command_alignment, style_hit};
use crate::copilot::{Camera, Passenger, Session, Situation};
use crate::domain::{ScenarioKind, percentile};
use crate::policy::{ActionMatrix, Envelope, PolicyModel, Style};
use crate::sim::Weather;

/// A co-pilot `Session` seen by `eval drive` and `eval alignment`: a passenger
/// without memory, looking through the simulated camera, deciding from the
/// baseline matrix. What it returns has passed the safety envelope.
pub struct ModelPolicy {
    session: Session,
}

impl ModelPolicy {
    pub fn new(model: Arc<dyn PolicyModel>, envelope: &Envelope) -> ModelPolicy {
        let passenger = Passenger::new("evaluation", "evaluation passenger");
        ModelPolicy {
            session: Session::new(passenger, model, envelope.clone())
                .with_camera(Camera::simulated()),
        }
    }
}

impl DrivePolicy for ModelPolicy {
    fn name(&self) -> String {
        self.session.model().name().to_string()
    }

    fn decide(
        &self,
        instruction: Option<&Instruction>,
        scenario: ScenarioKind,
        weather: Weather,
    ) -> Decided {
        let started = std::time::Instant::now();
        let text = instruction.map_or("", |i| i.text.as_str());
        let baseline = self.session.envelope().ranges().default_matrix();
        let at = Situation::new(Some(scenario), Some(weather));
        let (matrix, clamps, fallback) = if text.trim().is_empty() {
            (baseline, 0, None)
        } else {
            match self.session.decide_with(text, &at, &baseline, vec![]) {
                Ok(d) => (d.policy.matrix, d.policy.clamps.len(), d.policy.fallback),
                // A failing model leaves the baseline matrix in force.
                Err(e) => {
                    tracing::warn!("policy failed during eval: {e}");
                    let why = format!("{e}; the matrix in force stayed");
                    (baseline, 0, Some(why))
                }
            }
        };
        Decided {
            matrix,
            clamps,
            fallback,
            latency: Some(started.elapsed()),
            stages: self.session.model().last_stages(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct AlignmentItem {
    pub text: String,
    pub scenario: ScenarioKind,
    pub level: u8,
    pub style_expected: Style,
    pub style: Option<Style>,
    pub matrix: ActionMatrix,
    pub command_alignment: f64,
    pub style_hit: bool,
    pub latency_ms: f64,
    /// Per-stage latency of a language model (prompt, prefill, decode, parse), ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stages_ms: Option<serde_json::Value>,
    /// Why the policy's own model did not decide this item, when it did not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
    /// Parameters the safety envelope had to bring back inside (0 for an
    /// answer that was inside it).
    pub clamps: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct LevelSummary {
    pub n: usize,
    pub mean_command_alignment: f64,
    pub style_hit_rate: f64,
    pub style_accuracy: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct AlignmentSummary {
    pub n: usize,
    pub mean_command_alignment: f64,
    pub style_hit_rate: f64,
    pub style_accuracy: f64,
    pub by_level: BTreeMap<String, LevelSummary>,
    /// Items a fallback decided instead of the policy's own model.
    pub fallbacks: usize,
    /// Style hit among the items the policy's own model decided (None when
    /// it decided none): what a language model answers, its fallbacks apart.
    pub own_style_hit_rate: Option<f64>,
    /// Answers the envelope had to clamp (a parameter outside it).
    pub clamped: usize,
    /// Decision time per item, ms.
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct AlignmentReport {
    pub policy: String,
    pub items: Vec<AlignmentItem>,
    pub summary: AlignmentSummary,
}

fn summarise(items: &[&AlignmentItem]) -> LevelSummary {
    let n = items.len().max(1) as f64;
    LevelSummary {
        n: items.len(),
        mean_command_alignment: items.iter().map(|i| i.command_alignment).sum::<f64>() / n,
        style_hit_rate: 100.0 * items.iter().filter(|i| i.style_hit).count() as f64 / n,
        style_accuracy: 100.0
            * items
                .iter()
                .filter(|i| i.style == Some(i.style_expected))
                .count() as f64
            / n,
    }
}

/// Runs every instruction through `policy` (in its own weather, or sunny).
pub fn run_alignment(
    policy: &dyn DrivePolicy,
    style_of: &dyn Fn(&Instruction, &ActionMatrix) -> Option<Style>,
    envelope: &Envelope,
    weights: &ScoreWeights,
    instructions: &[Instruction],
) -> AlignmentReport {
    let items: Vec<AlignmentItem> = instructions
        .iter()
        .map(|ins| {
            let weather = ins.weather.unwrap_or(Weather::Sunny);
            let d = policy.decide(Some(ins), ins.scenario, weather);
            let m = d.matrix;
            AlignmentItem {
                text: ins.text.clone(),
                scenario: ins.scenario,
                level: ins.level,
                style_expected: ins.style,
                style: style_of(ins, &m),
                matrix: m,
                command_alignment: command_alignment(
                    envelope.ranges(),
                    weights,
                    &m,
                    ins.style,
                    Some(ins.scenario),
                ),
                style_hit: style_hit(envelope.ranges(), &m, ins.style, Some(ins.scenario)),
                latency_ms: d.latency.unwrap_or(Duration::ZERO).as_secs_f64() * 1e3,
                stages_ms: d.stages.clone(),
                fallback: d.fallback.clone(),
                clamps: d.clamps,
            }
        })
        .collect();
    let all: Vec<&AlignmentItem> = items.iter().collect();
    let own: Vec<&AlignmentItem> = items.iter().filter(|i| i.fallback.is_none()).collect();
    let latencies: Vec<f64> = items.iter().map(|i| i.latency_ms).collect();
    let s = summarise(&all);
    let by_level = (1..=3u8)
        .map(|l| {
            let of: Vec<&AlignmentItem> = items.iter().filter(|i| i.level == l).collect();
            (l.to_string(), summarise(&of))
        })
        .collect();
    AlignmentReport {
        policy: policy.name(),
        summary: AlignmentSummary {
            n: s.n,
            mean_command_alignment: s.mean_command_alignment,
            style_hit_rate: s.style_hit_rate,
            style_accuracy: s.style_accuracy,
            by_level,
            fallbacks: items.len() - own.len(),
            own_style_hit_rate: (!own.is_empty()).then(|| summarise(&own).style_hit_rate),
            clamped: items.iter().filter(|i| i.clamps > 0).count(),
            latency_p50_ms: percentile(&latencies, 0.5).unwrap_or(0.0),
            latency_p99_ms: percentile(&latencies, 0.99).unwrap_or(0.0),
        },
        items,
    }
}

/// The style whose intervals hold most of the matrix' parameters.
pub fn nearest_style(envelope: &Envelope, scenario: ScenarioKind, m: &ActionMatrix) -> Style {
    let r = envelope.ranges();
    Style::ALL
        .into_iter()
        .max_by_key(|s| r.params_inside(m, *s, Some(scenario)))
        .unwrap_or(Style::Moderate)
}
