//! The numbers that shape behaviour live in `assets/`; they are compiled into the
//! binary (so it runs from any directory) and parsed once at start-up.

use serde::de::DeserializeOwned;
use thiserror::Error;

/// Shipped asset files, by their path under `assets/`.
pub(crate) const RANGES: (&str, &str) = (
    "policy/ranges.toml",
    include_str!("../assets/policy/ranges.toml"),
);
pub(crate) const PLACEMENT: (&str, &str) = (
    "policy/placement.toml",
    include_str!("../assets/policy/placement.toml"),
);
pub(crate) const LEXICON: (&str, &str) = (
    "policy/lexicon.toml",
    include_str!("../assets/policy/lexicon.toml"),
);
pub(crate) const UNDERSTANDING: (&str, &str) = (
    "policy/understanding.toml",
    include_str!("../assets/policy/understanding.toml"),
);
/// Written by `drivetune train understanding`.
pub(crate) const UNDERSTANDING_HEAD: (&str, &str) = (
    "policy/understanding_head.json",
    include_str!("../assets/policy/understanding_head.json"),
);
pub(crate) const SYSTEM_PROMPT: (&str, &str) = (
    "prompts/system.md",
    include_str!("../assets/prompts/system.md"),
);
pub const DBC: (&str, &str) = (
    "can/drivetune_dbw.dbc",
    include_str!("../assets/can/drivetune_dbw.dbc"),
);
pub const SAFETY: (&str, &str) = (
    "vehicle/safety.toml",
    include_str!("../assets/vehicle/safety.toml"),
);
pub(crate) const CONTROLLER: (&str, &str) = (
    "control/controller.toml",
    include_str!("../assets/control/controller.toml"),
);
pub(crate) const MANOEUVRES: (&str, &str) = (
    "sim/manoeuvres.toml",
    include_str!("../assets/sim/manoeuvres.toml"),
);
pub(crate) const VEHICLE: (&str, &str) = (
    "vehicle/rx450h.toml",
    include_str!("../assets/vehicle/rx450h.toml"),
);
pub const WEATHER: (&str, &str) = (
    "sim/weather.toml",
    include_str!("../assets/sim/weather.toml"),
);
pub(crate) const SCENE_READING: (&str, &str) = (
    "scene/reading.toml",
    include_str!("../assets/scene/reading.toml"),
);
pub(crate) const EVAL_WEIGHTS: (&str, &str) = (
    "eval/weights.toml",
    include_str!("../assets/eval/weights.toml"),
);
pub(crate) const EMBEDDER: (&str, &str) = (
    "memory/embedder.toml",
    include_str!("../assets/memory/embedder.toml"),
);
pub(crate) const MEMORY_STORE: (&str, &str) = (
    "memory/store.toml",
    include_str!("../assets/memory/store.toml"),
);
pub(crate) const PRESETS: (&str, &str) = (
    "memory/presets.toml",
    include_str!("../assets/memory/presets.toml"),
);
pub(crate) const STUDY: (&str, &str) =
    ("eval/study.toml", include_str!("../assets/eval/study.toml"));
pub(crate) const PAPER: (&str, &str) =
    ("eval/paper.toml", include_str!("../assets/eval/paper.toml"));
/// The short prompt of the fine-tuned language model (the compact answer).
pub(crate) const COMPACT_PROMPT: (&str, &str) = (
    "prompts/compact.md",
    include_str!("../assets/prompts/compact.md"),
);
/// The training corpus: the language model's few-shot examples come from it.
pub(crate) const TRAIN_CORPUS: (&str, &str) = (
    "instructions/train.jsonl",
    include_str!("../assets/instructions/train.jsonl"),
);
pub(crate) const LLM: (&str, &str) = ("llm/model.toml", include_str!("../assets/llm/model.toml"));

pub(crate) const SCENARIOS: [(&str, &str); 3] = [
    (
        "scenarios/acceleration.toml",
        include_str!("../assets/scenarios/acceleration.toml"),
    ),
    (
        "scenarios/lane_change.toml",
        include_str!("../assets/scenarios/lane_change.toml"),
    ),
    (
        "scenarios/left_turn.toml",
        include_str!("../assets/scenarios/left_turn.toml"),
    ),
];
/// The dev set as shipped (tests read it; the binary reads the file).
#[cfg(test)]
pub(crate) const DEV_INSTRUCTIONS: (&str, &str) = (
    "instructions/dev.jsonl",
    include_str!("../assets/instructions/dev.jsonl"),
);

#[derive(Debug, Error)]
pub enum AssetError {
    #[error("asset {path}: {source}")]
    Parse {
        path: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("asset {path}: {message}")]
    Invalid { path: String, message: String },
}

/// Parses one TOML asset into its typed form.
pub(crate) fn parse_toml<T: DeserializeOwned>((path, text): (&str, &str)) -> Result<T, AssetError> {
    toml::from_str(text).map_err(|source| AssetError::Parse {
        path: path.to_string(),
        source,
    })
}
