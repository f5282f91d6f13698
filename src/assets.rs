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

/// Every embedded asset, for the check below.
const EMBEDDED: [(&str, &str); 25] = [
    RANGES,
    PLACEMENT,
    LEXICON,
    UNDERSTANDING,
    UNDERSTANDING_HEAD,
    SYSTEM_PROMPT,
    DBC,
    SAFETY,
    CONTROLLER,
    MANOEUVRES,
    VEHICLE,
    WEATHER,
    SCENE_READING,
    EVAL_WEIGHTS,
    EMBEDDER,
    MEMORY_STORE,
    PRESETS,
    STUDY,
    PAPER,
    COMPACT_PROMPT,
    TRAIN_CORPUS,
    LLM,
    SCENARIOS[0],
    SCENARIOS[1],
    SCENARIOS[2],
];

/// The embedded assets that differ from the files under `assets_dir` (a
/// checkout's `assets/`): what a retrain wrote since the binary was built.
/// The binary runs on what it embeds, so a `drivetune train understanding`
/// followed by an evaluation or an export without a rebuild would measure
/// the old head (session 28 did, once). A file missing there is not stale:
/// an installed binary has no checkout beside it.
pub fn stale_in(assets_dir: &std::path::Path) -> Vec<&'static str> {
    EMBEDDED
        .iter()
        .filter(|(path, text)| {
            std::fs::read_to_string(assets_dir.join(path)).is_ok_and(|on_disk| on_disk != *text)
        })
        .map(|(path, _)| *path)
        .collect()
}

/// [`stale_in`] for the checkout the binary was built from.
pub fn stale_in_checkout() -> Vec<&'static str> {
    stale_in(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets"))
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkout_file_that_differs_from_the_embedded_one_is_stale() {
        let dir = tempfile::tempdir().unwrap();
        let write = |(path, text): (&str, &str)| {
            let file = dir.path().join(path);
            std::fs::create_dir_all(file.parent().unwrap()).unwrap();
            std::fs::write(file, text).unwrap();
        };
        write(LEXICON);
        write((UNDERSTANDING_HEAD.0, "{\"retrained\": true}"));
        // Every other asset is missing there, as beside an installed binary.
        assert_eq!(stale_in(dir.path()), vec![UNDERSTANDING_HEAD.0]);
        // The checkout this crate is built from matches what it embeds.
        assert!(stale_in_checkout().is_empty(), "{:?}", stale_in_checkout());
    }
}
