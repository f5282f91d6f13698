//! The paper's translation f(I, S, V, H) -> P as a component any backend plugs
//! into. Every decision passes the safety envelope before anyone uses it.

use std::time::{Duration, Instant};

use image::RgbImage;
use serde::Serialize;
use thiserror::Error;

use super::{ActionMatrix, Clamp, Envelope, Style};
use crate::domain::{ScenarioKind, Weather};
use crate::scene::{SceneDescription, SceneError, analyse};

/// One retrieved past trip of this passenger: H = [I, D, P, F].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HistoryEntry {
    pub instruction: String,
    pub scene: String,
    pub matrix: ActionMatrix,
    pub rating: Option<u8>,
    pub feedback: Option<String>,
}

/// The longest instruction read; the rest is ignored and the decision says so.
pub(crate) const MAX_INSTRUCTION_CHARS: usize = 2000;

pub struct PolicyInput<'a> {
    /// I: what the passenger said or typed.
    pub instruction: &'a str,
    /// S: the system message (used verbatim by language-model backends).
    pub system_message: &'a str,
    /// V: the camera frame, when there is one.
    pub frame: Option<&'a RgbImage>,
    /// The scene, when the caller already knows it: read from `frame` once
    /// (the co-pilot session does this for every decision), or known without
    /// a frame (simulator, tests). Backends read the frame only without it.
    pub scene_hint: Option<SceneDescription>,
    /// H: retrieved history.
    pub history: &'a [HistoryEntry],
    pub scenario: Option<ScenarioKind>,
}

impl PolicyInput<'_> {
    /// The scene this decision is made in: the one given, else the frame as
    /// the analyser reads it, else a clear day.
    pub fn scene(&self) -> SceneDescription {
        match (&self.scene_hint, self.frame) {
            (Some(known), _) => known.clone(),
            (None, Some(frame)) => analyse(frame).0,
            (None, None) => SceneDescription::from_weather(Weather::Sunny),
        }
    }
}

/// What a backend proposes, before the envelope.
#[derive(Debug, Clone)]
pub struct Proposal {
    pub matrix: ActionMatrix,
    pub scene: SceneDescription,
    pub reasoning: String,
    pub style: Style,
    /// Why the backend's own answer was not used, when another model
    /// decided in its place (a language model's built-in fallback).
    pub fallback: Option<String>,
}

/// A decision as the rest of the system sees it.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyDecision {
    pub matrix: ActionMatrix,
    pub scene_description: SceneDescription,
    pub reasoning: String,
    pub style: Style,
    #[serde(serialize_with = "as_ms")]
    pub latency: Duration,
    pub clamps: Vec<Clamp>,
    /// Why the backend's own answer was not used, when a fallback decided.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
}

fn as_ms<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64() * 1e3)
}

#[derive(Debug, Error)]
pub enum PolicyError {
    #[error("the instruction is empty: say or type what you would like the car to do")]
    EmptyInstruction,
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("policy model failed: {0}")]
    Model(String),
}

/// Told what a backend's answer says so far, as it is written (the screen
/// shows a language model's reasoning while it decodes).
pub type Partial<'a> = &'a (dyn Fn(&str) + Sync);

pub trait PolicyModel: Send + Sync {
    fn name(&self) -> &str;
    fn propose(&self, input: &PolicyInput<'_>) -> Result<Proposal, PolicyError>;
    /// `propose`, telling `partial` what the answer says so far while it is
    /// written. A backend that answers at once need not override it.
    fn propose_streaming(
        &self,
        input: &PolicyInput<'_>,
        partial: Partial<'_>,
    ) -> Result<Proposal, PolicyError> {
        let _ = partial;
        self.propose(input)
    }
    /// Where the latest proposal's time went, for backends that measure it.
    fn last_stages(&self) -> Option<serde_json::Value> {
        None
    }
}

/// Runs a backend and passes its proposal through the envelope, starting from
/// the matrix in force.
pub fn decide(
    model: &dyn PolicyModel,
    envelope: &Envelope,
    current: &ActionMatrix,
    input: &PolicyInput<'_>,
) -> Result<PolicyDecision, PolicyError> {
    decide_streaming(model, envelope, current, input, &|_| {})
}

/// `decide`, telling `partial` what the backend's answer says so far.
pub fn decide_streaming(
    model: &dyn PolicyModel,
    envelope: &Envelope,
    current: &ActionMatrix,
    input: &PolicyInput<'_>,
    partial: Partial<'_>,
) -> Result<PolicyDecision, PolicyError> {
    if input.instruction.trim().is_empty() {
        return Err(PolicyError::EmptyInstruction);
    }
    let started = Instant::now();
    let p = model.propose_streaming(input, partial)?;
    let checked = envelope.apply(current, &p.matrix);
    let mut reasoning = p.reasoning;
    if !checked.clamps.is_empty() {
        let names: Vec<String> = checked
            .clamps
            .iter()
            .map(|c| format!("{} ({:?})", c.param, c.reason))
            .collect();
        reasoning.push_str(&format!(" Safety envelope adjusted: {}.", names.join(", ")));
    }
    Ok(PolicyDecision {
        matrix: checked.matrix,
        scene_description: p.scene,
        reasoning,
        style: p.style,
        latency: started.elapsed(),
        clamps: checked.clamps,
        fallback: p.fallback,
    })
}
