//! What runs on board: the built-in model with its learned reader when the
//! sentence encoder's file is there, the lexicon alone (and why) when not.
//! Every entry point that decides for a passenger builds its model here, so
//! the screen, `ask` and the evaluations read requests the same way; the
//! language model, when asked for, opens here too.

use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

use crate::assets::AssetError;
use crate::llm::{LlmConfig, LlmError, LlmPolicy, OutputMode};
use crate::memory::MiniLmEmbedder;
use crate::policy::understanding::HeadFile;
use crate::policy::{BuiltinModel, Ranges, Understanding, UnderstandingError, system_message};

/// The learned understanding stage: the shipped head on the encoder at `path`.
pub fn open_understanding(path: &Path) -> Result<Understanding, UnderstandingError> {
    open_understanding_with(path, HeadFile::shipped()?)
}

/// `head` on the MiniLM encoder at `path` (refused when they do not match).
pub fn open_understanding_with(
    path: &Path,
    head: HeadFile,
) -> Result<Understanding, UnderstandingError> {
    let encoder =
        MiniLmEmbedder::open(path).map_err(|e| UnderstandingError::Encoder(e.to_string()))?;
    Understanding::new(Arc::new(encoder), head)
}

/// The built-in model as the car runs it: with the learned reader on
/// `$DRIVETUNE_MODELS/all-MiniLM-L6-v2.gguf` (else `models/`), or on the
/// lexicon alone with the reason, which `reader_status()` tells.
pub fn builtin_model() -> Result<BuiltinModel, AssetError> {
    let model = BuiltinModel::shipped()?;
    Ok(match open_understanding(&MiniLmEmbedder::default_path()) {
        Ok(u) => model.with_understanding(u),
        Err(e) => {
            tracing::warn!("learned reader off: {e}");
            model.lexicon_only(e.to_string())
        }
    })
}

/// Which reader `--reader` asks for in evaluations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReaderChoice {
    /// The learned reader when its files are there (the product's behaviour).
    Auto,
    Lexicon,
}

pub fn builtin_model_with(choice: ReaderChoice) -> Result<BuiltinModel, AssetError> {
    match choice {
        ReaderChoice::Auto => builtin_model(),
        ReaderChoice::Lexicon => BuiltinModel::shipped(),
    }
}

/// Which model decides for the passenger: the built-in one, or the language
/// model of assets/llm/model.toml in one of its two answer modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Builtin,
    /// `llm`: the fine-tuned adapter's compact answer (style and six
    /// numbers); `llm-style`: the base model zero-shot picks a style (the
    /// matrix placed from its ranges); `llm-full`: zero-shot, the JSON answer
    /// with the six numbers.
    Llm(OutputMode),
}

impl Backend {
    pub const ALL: [Backend; 4] = [
        Backend::Builtin,
        Backend::Llm(OutputMode::Compact),
        Backend::Llm(OutputMode::Style),
        Backend::Llm(OutputMode::Full),
    ];

    pub fn name(self) -> &'static str {
        match self {
            Backend::Builtin => "builtin",
            Backend::Llm(OutputMode::Compact) => "llm",
            Backend::Llm(OutputMode::Style) => "llm-style",
            Backend::Llm(OutputMode::Full) => "llm-full",
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no backend.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown model '{0}' (expected builtin, llm, llm-style or llm-full)")]
pub struct UnknownBackend(pub String);

impl FromStr for Backend {
    type Err = UnknownBackend;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Backend::ALL
            .into_iter()
            .find(|b| b.name() == s.trim())
            .ok_or_else(|| UnknownBackend(s.trim().to_string()))
    }
}

/// The language model of assets/llm/model.toml in `mode`, with its decision
/// budget replaced when one is given.
pub fn open_language_model(
    mode: OutputMode,
    ranges: Ranges,
    budget_ms: Option<u64>,
) -> Result<LlmPolicy, LlmError> {
    let mut cfg = LlmConfig::shipped().map_err(|e| LlmError::Load {
        path: crate::assets::LLM.0.to_string(),
        why: e.to_string(),
    })?;
    cfg.use_mode(mode);
    if let Some(b) = budget_ms {
        cfg.budget_ms = b;
    }
    let path = cfg.model_path();
    let shared = system_message(&ranges, "", None, "");
    let policy = LlmPolicy::open(&path, cfg, ranges)?;
    // The system message's long common part goes into the cache now, so the
    // first decision is not spent prefilling it (and does not run out of its
    // budget doing so).
    let started = std::time::Instant::now();
    let tokens = policy.prefill(&shared)?;
    tracing::info!(
        tokens,
        ms = started.elapsed().as_secs_f64() * 1e3,
        "language model: system message prefilled"
    );
    Ok(policy)
}
