//! What runs on board: the built-in model with its learned reader when the
//! sentence encoder's file is there, the lexicon alone (and why) when not.
//! Every entry point that decides for a passenger builds its model here, so
//! the screen, `ask` and the evaluations read requests the same way.

use std::path::Path;
use std::sync::Arc;

use crate::assets::AssetError;
use crate::memory::MiniLmEmbedder;
use crate::policy::understanding::HeadFile;
use crate::policy::{BuiltinModel, Understanding, UnderstandingError};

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
