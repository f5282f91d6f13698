//! The numbers that shape behaviour live in `assets/`; they are compiled into the
//! binary (so it runs from any directory) and parsed once at start-up.

use serde::de::DeserializeOwned;
use thiserror::Error;

/// Declares each shipped asset once: a constant `(path under assets/, text)`
/// compiled into the binary, registered in [`EMBEDDED`] for the staleness
/// check, so an asset added later cannot escape it.
macro_rules! embedded_assets {
    ($($(#[doc = $doc:literal])* $vis:vis $name:ident = $path:literal;)*) => {
        $(
            $(#[doc = $doc])*
            $vis const $name: (&str, &str) =
                ($path, include_str!(concat!("../assets/", $path)));
        )*
        /// Every embedded asset, for [`stale_in`].
        const EMBEDDED: &[(&str, &str)] = &[$($name),*];
    };
}

// Shipped asset files, by their path under `assets/`.
embedded_assets! {
    pub(crate) RANGES = "policy/ranges.toml";
    pub(crate) PLACEMENT = "policy/placement.toml";
    pub(crate) LEXICON = "policy/lexicon.toml";
    pub(crate) UNDERSTANDING = "policy/understanding.toml";
    /// Written by `drivetune train understanding`.
    pub(crate) UNDERSTANDING_HEAD = "policy/understanding_head.json";
    pub(crate) SYSTEM_PROMPT = "prompts/system.md";
    pub DBC = "can/drivetune_dbw.dbc";
    pub SAFETY = "vehicle/safety.toml";
    pub(crate) CONTROLLER = "control/controller.toml";
    pub(crate) MANOEUVRES = "sim/manoeuvres.toml";
    pub(crate) VEHICLE = "vehicle/rx450h.toml";
    pub WEATHER = "sim/weather.toml";
    pub(crate) SCENE_READING = "scene/reading.toml";
    pub(crate) EVAL_WEIGHTS = "eval/weights.toml";
    pub(crate) EMBEDDER = "memory/embedder.toml";
    pub(crate) MEMORY_STORE = "memory/store.toml";
    pub(crate) PRESETS = "memory/presets.toml";
    pub(crate) STUDY = "eval/study.toml";
    pub(crate) PAPER = "eval/paper.toml";
    /// The short prompt of the fine-tuned language model (the compact answer).
    pub(crate) COMPACT_PROMPT = "prompts/compact.md";
    /// The training corpus: the language model's few-shot examples come from it.
    pub(crate) TRAIN_CORPUS = "instructions/train.jsonl";
    pub(crate) LLM = "llm/model.toml";
    SCENARIO_ACCELERATION = "scenarios/acceleration.toml";
    SCENARIO_LANE_CHANGE = "scenarios/lane_change.toml";
    SCENARIO_LEFT_TURN = "scenarios/left_turn.toml";
}

pub(crate) const SCENARIOS: [(&str, &str); 3] = [
    SCENARIO_ACCELERATION,
    SCENARIO_LANE_CHANGE,
    SCENARIO_LEFT_TURN,
];
/// The dev set as shipped (tests read it; the binary reads the file, so it is
/// no embedded asset).
#[cfg(test)]
pub(crate) const DEV_INSTRUCTIONS: (&str, &str) = (
    "instructions/dev.jsonl",
    include_str!("../assets/instructions/dev.jsonl"),
);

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
