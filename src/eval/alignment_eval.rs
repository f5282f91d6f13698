//! `eval alignment`: every instruction of a set through a policy model, scored
//! by command alignment and style hit, overall and per directness level.

use std::collections::BTreeMap;
use std::time::Duration;

use image::RgbImage;
use serde::Serialize;

use super::{Decided, DrivePolicy, Instruction, ScoreWeights, command_alignment, style_hit};
use crate::policy::{ActionMatrix, Envelope, PolicyInput, PolicyModel, Style, system_message};
use crate::scene::analyse;
use crate::scene::synth::{DrawStyle, render};
use crate::sim::{Scenario, Weather};

/// Synthetic camera frames for every scenario × weather, rendered once: what
/// the policy "sees" in evaluations.
pub struct FrameSet {
    frames: BTreeMap<(String, Weather), RgbImage>,
}

impl FrameSet {
    pub fn synthetic() -> FrameSet {
        let mut frames = BTreeMap::new();
        for s in Scenario::NAMES {
            for w in Weather::ALL {
                frames.insert(
                    (s.to_string(), w),
                    render(s, w, DrawStyle::Shipped, 1, 320, 180),
                );
            }
        }
        FrameSet { frames }
    }

    pub fn get(&self, scenario: &str, weather: Weather) -> Option<&RgbImage> {
        self.frames.get(&(scenario.to_string(), weather))
    }
}

/// A `PolicyModel` seen by `eval drive`: it is shown the synthetic frame of the
/// trip's scenario and weather.
pub struct ModelPolicy<'a> {
    pub model: &'a dyn PolicyModel,
    pub envelope: &'a Envelope,
    pub frames: FrameSet,
}

impl DrivePolicy for ModelPolicy<'_> {
    fn name(&self) -> String {
        self.model.name().to_string()
    }

    fn decide(
        &self,
        instruction: Option<&Instruction>,
        scenario: &str,
        weather: Weather,
    ) -> Decided {
        let started = std::time::Instant::now();
        let text = instruction.map_or("", |i| i.text.as_str());
        let frame = self.frames.get(scenario, weather);
        // S carries what the camera shows, never the simulator's ground truth.
        let scene_text = frame.map_or_else(|| "no camera frame".to_string(), |f| analyse(f).0.text);
        let system = system_message(
            self.envelope.ranges(),
            "evaluation passenger",
            Some(scenario),
            &scene_text,
        );
        let input = PolicyInput {
            instruction: text,
            system_message: &system,
            frame,
            scene_hint: None,
            history: &[],
            scenario: Some(scenario),
        };
        let matrix = match self.model.propose(&input) {
            Ok(p) => p.matrix,
            // A failing model leaves the baseline matrix in force.
            Err(e) => {
                tracing::warn!("policy failed during eval: {e}");
                self.envelope.ranges().default_matrix()
            }
        };
        Decided {
            matrix,
            latency: Some(started.elapsed()),
            stages: self.model.last_stages(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct AlignmentItem {
    pub text: String,
    pub scenario: String,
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
    let baseline = envelope.ranges().default_matrix();
    let items: Vec<AlignmentItem> = instructions
        .iter()
        .map(|ins| {
            let weather = ins.weather.unwrap_or(Weather::Sunny);
            let d = policy.decide(Some(ins), &ins.scenario, weather);
            let m = envelope.apply(&baseline, &d.matrix).matrix;
            AlignmentItem {
                text: ins.text.clone(),
                scenario: ins.scenario.clone(),
                level: ins.level,
                style_expected: ins.style,
                style: style_of(ins, &m),
                matrix: m,
                command_alignment: command_alignment(
                    envelope.ranges(),
                    weights,
                    &m,
                    ins.style,
                    Some(&ins.scenario),
                ),
                style_hit: style_hit(envelope.ranges(), &m, ins.style, Some(&ins.scenario)),
                latency_ms: d.latency.unwrap_or(Duration::ZERO).as_secs_f64() * 1e3,
                stages_ms: d.stages.clone(),
            }
        })
        .collect();
    let all: Vec<&AlignmentItem> = items.iter().collect();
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
        },
        items,
    }
}

/// The style whose intervals hold most of the matrix' parameters.
pub fn nearest_style(envelope: &Envelope, scenario: &str, m: &ActionMatrix) -> Style {
    let r = envelope.ranges();
    Style::ALL
        .into_iter()
        .max_by_key(|s| r.params_inside(m, *s, Some(scenario)))
        .unwrap_or(Style::Moderate)
}
