//! One passenger's co-pilot: the paper's pipeline from a request to the matrix
//! in force and back to memory. Every entry point (the screen, `ask`, the
//! demo, the evaluations) goes through here, so they cannot drift apart.

use std::sync::Arc;

use serde::Serialize;
use thiserror::Error;

use super::{Camera, Situation};
use crate::domain::ScenarioKind;
use crate::memory::{MemoryEntry, MemoryError, MemoryStore, Outcome, Retrieved};
use crate::policy::{
    ActionMatrix, Envelope, Partial, PolicyDecision, PolicyError, PolicyInput, PolicyModel,
    system_message,
};
use crate::scene::SceneDescription;

#[derive(Debug, Error)]
pub enum SessionError {
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error(transparent)]
    Memory(#[from] MemoryError),
    #[error("memory unavailable: nothing was stored")]
    NoMemory,
    #[error("the decision task failed: {0}")]
    Task(String),
}

/// Who rides: the name memory files them under and the one the model is told.
#[derive(Debug, Clone, PartialEq)]
pub struct Passenger {
    pub name: String,
    pub display_name: String,
}

impl Passenger {
    pub fn new(name: &str, display_name: &str) -> Passenger {
        Passenger {
            name: name.to_string(),
            display_name: display_name.to_string(),
        }
    }
}

/// What one request came to.
#[derive(Debug, Clone, Serialize)]
pub struct Decision {
    #[serde(flatten)]
    pub policy: PolicyDecision,
    /// H: the past trips the decision was shown.
    pub retrieved: Vec<Retrieved>,
    /// S as the model got it.
    #[serde(skip)]
    pub system_message: String,
    /// Whether the scene came from a camera frame (else a hint, else assumed).
    pub scene_from_frame: bool,
    /// Why memory took no part, when it did not (the ride goes on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub memory_note: Option<String>,
    #[serde(skip)]
    pub situation: Situation,
}

/// The co-pilot of one passenger. Cloning is cheap (shared parts), so a clone
/// can decide on another thread while the screen keeps drawing.
#[derive(Clone)]
pub struct Session {
    passenger: Passenger,
    model: Arc<dyn PolicyModel>,
    envelope: Arc<Envelope>,
    memory: Option<Arc<MemoryStore>>,
    camera: Camera,
    history_size: usize,
}

impl Session {
    /// A session without memory or camera; add them with the `with_` methods.
    pub fn new(passenger: Passenger, model: Arc<dyn PolicyModel>, envelope: Envelope) -> Session {
        Session {
            passenger,
            model,
            envelope: Arc::new(envelope),
            memory: None,
            camera: Camera::None,
            history_size: 3,
        }
    }

    pub fn with_memory(mut self, memory: Option<Arc<MemoryStore>>) -> Session {
        self.memory = memory;
        self
    }

    pub fn with_camera(mut self, camera: Camera) -> Session {
        self.camera = camera;
        self
    }

    /// k: how many past trips each decision is shown.
    pub fn with_history_size(mut self, k: usize) -> Session {
        self.history_size = k;
        self
    }

    /// Swaps the backend (a language model that finished loading).
    pub(crate) fn set_model(&mut self, model: Arc<dyn PolicyModel>) {
        self.model = model;
    }

    pub fn model(&self) -> &dyn PolicyModel {
        self.model.as_ref()
    }

    pub fn passenger(&self) -> &Passenger {
        &self.passenger
    }

    pub fn envelope(&self) -> &Envelope {
        &self.envelope
    }

    pub fn memory(&self) -> Option<&Arc<MemoryStore>> {
        self.memory.as_ref()
    }

    /// How many of this passenger's writes wait in the car's queue for the
    /// fleet's store (0 without a memory, or with a local one).
    pub fn waiting_writes(&self) -> Result<usize, crate::memory::MemoryError> {
        match &self.memory {
            Some(m) => m.pending(&self.passenger.name),
            None => Ok(0),
        }
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The scene as the car understands it at `at`: the camera frame read by
    /// the analyser when there is one, else what the weather implies.
    pub(crate) fn look(&self, at: &Situation) -> (SceneDescription, bool) {
        self.camera.read(at)
    }

    /// H: this passenger's most similar past trips. A failing memory gives
    /// none and says why; it never stops a decision.
    pub(crate) async fn recall(
        &self,
        text: &str,
        at: &Situation,
    ) -> (Vec<Retrieved>, Option<String>) {
        let Some(store) = &self.memory else {
            return (vec![], None);
        };
        match store
            .retrieve(
                &self.passenger.name,
                text,
                at.scenario.map(ScenarioKind::name),
                self.history_size,
            )
            .await
        {
            Ok(r) => (r, None),
            Err(e) => {
                tracing::warn!("retrieval failed: {e}");
                (
                    vec![],
                    Some(format!("memory unavailable ({e}); decided without history")),
                )
            }
        }
    }

    /// The whole request: recall, look, decide (off the async threads).
    pub async fn decide(
        &self,
        text: &str,
        at: &Situation,
        current: &ActionMatrix,
    ) -> Result<Decision, SessionError> {
        self.decide_streaming(text, at, current, |_| {}).await
    }

    /// `decide`, telling `partial` what the model's answer says so far while
    /// it is written (a language model's reasoning, token by token).
    pub async fn decide_streaming(
        &self,
        text: &str,
        at: &Situation,
        current: &ActionMatrix,
        partial: impl Fn(&str) + Send + Sync + 'static,
    ) -> Result<Decision, SessionError> {
        let (retrieved, note) = self.recall(text, at).await;
        let (this, text, at, current) = (self.clone(), text.to_string(), at.clone(), *current);
        let mut d = tokio::task::spawn_blocking(move || {
            this.decide_with_partial(&text, &at, &current, retrieved, &partial)
        })
        .await
        .map_err(|e| SessionError::Task(e.to_string()))??;
        d.memory_note = note;
        Ok(d)
    }

    /// One decision from the history given: scene from the camera, the
    /// system message, the backend, the safety envelope. Synchronous, for
    /// evaluations that decide thousands of times on worker threads.
    pub fn decide_with(
        &self,
        text: &str,
        at: &Situation,
        current: &ActionMatrix,
        retrieved: Vec<Retrieved>,
    ) -> Result<Decision, SessionError> {
        self.decide_with_partial(text, at, current, retrieved, &|_| {})
    }

    fn decide_with_partial(
        &self,
        text: &str,
        at: &Situation,
        current: &ActionMatrix,
        retrieved: Vec<Retrieved>,
        partial: Partial<'_>,
    ) -> Result<Decision, SessionError> {
        let frame = self.camera.frame(at);
        let (scene, scene_from_frame) = self.look(at);
        let system = system_message(
            self.envelope.ranges(),
            &self.passenger.display_name,
            at.scenario,
            &scene.text,
        );
        let history: Vec<_> = retrieved.iter().map(|r| r.entry.to_history()).collect();
        let input = PolicyInput {
            instruction: text,
            system_message: &system,
            frame,
            // Read once here; the backend does not read the frame again.
            scene_hint: Some(scene),
            history: &history,
            scenario: at.scenario,
        };
        let policy = crate::policy::decide_streaming(
            self.model.as_ref(),
            &self.envelope,
            current,
            &input,
            partial,
        )?;
        Ok(Decision {
            policy,
            retrieved,
            system_message: system,
            scene_from_frame,
            memory_note: None,
            situation: at.clone(),
        })
    }

    /// The memory entry a decision becomes (unrated until the trip is over).
    pub fn entry_for(&self, text: &str, d: &Decision) -> MemoryEntry {
        let p = &d.policy;
        let mut e = MemoryEntry::new(text, &p.scene_description.text, p.matrix, &p.reasoning);
        e.scenario = d.situation.scenario.map(|s| s.name().to_string());
        e.weather = Some(p.scene_description.weather.to_string());
        e.style = Some(p.style.to_string());
        e
    }

    /// Writes an entry to this passenger's memory; returns its id.
    pub async fn remember(&self, entry: MemoryEntry) -> Result<String, SessionError> {
        let store = self.memory.as_ref().ok_or(SessionError::NoMemory)?;
        store
            .add(&self.passenger.name, std::slice::from_ref(&entry))
            .await?;
        Ok(entry.id)
    }

    /// How the trip of entry `id` went: rating, words, takeover, metrics.
    pub async fn finish(&self, id: &str, outcome: &Outcome) -> Result<(), SessionError> {
        let store = self.memory.as_ref().ok_or(SessionError::NoMemory)?;
        store
            .record_outcome(&self.passenger.name, id, outcome)
            .await?;
        Ok(())
    }
}
