//! What runs on board: the built-in model with its learned reader when the
//! sentence encoder's file is there, the lexicon alone (and why) when not.
//! Every entry point that decides for a passenger builds its model here, so
//! the screen, `ask` and the evaluations read requests the same way; the
//! language model, when asked for, opens here too.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

use sha2::{Digest, Sha256};

use crate::assets::AssetError;
use crate::llm::{LlmConfig, LlmError, LlmPolicy, OutputMode};
use crate::memory::MiniLmEmbedder;
use crate::policy::understanding::{EncoderOutOfFold, Example, HeadFile, TrainConfig, fold_of};
use crate::policy::{BuiltinModel, Ranges, Understanding, UnderstandingError, system_message};

/// Where the shipped fine-tunes of the encoder live.
const SHIPPED_ENCODER_ADAPTERS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/policy");

/// The encoder's adapter named in the understanding config: the models
/// folder first (a user's own fine-tune), else the shipped one.
pub fn encoder_adapter_path(name: &str) -> PathBuf {
    crate::llm::models_or_shipped(name, SHIPPED_ENCODER_ADAPTERS)
}

/// The MiniLM encoder at `path`, with the adapter `config` names: the
/// encoder the understanding head reads.
pub fn open_understanding_encoder(
    path: &Path,
    config: &TrainConfig,
) -> Result<MiniLmEmbedder, UnderstandingError> {
    let enc = |e: crate::memory::EmbedError| UnderstandingError::Encoder(e.to_string());
    let Some(name) = &config.encoder_lora else {
        return MiniLmEmbedder::open(path).map_err(enc);
    };
    // The adapter merged into the weights when `fetch_models.py` made that
    // file for this adapter (faster, the same vectors); else at run time.
    let adapter = encoder_adapter_path(name);
    let merged = MiniLmEmbedder::merged_path(path, &adapter);
    if merged.is_file() {
        match MiniLmEmbedder::open_merged(&merged, &adapter) {
            Ok(encoder) => return Ok(encoder),
            Err(e) => tracing::warn!("the adapter is applied at run time instead: {e}"),
        }
    }
    MiniLmEmbedder::open(path)
        .map_err(enc)?
        .with_adapter(&adapter)
        .map_err(enc)
}

/// A file's sha256 in hex: the identity the head's provenance records for
/// its corpus, encoder and adapter.
pub fn sha256_file(path: &Path) -> Result<String, UnderstandingError> {
    crate::memory::sha256_hex(path).map_err(|e| UnderstandingError::Head {
        path: path.display().to_string(),
        why: e.to_string(),
    })
}

/// One JSON line per corpus line, in corpus order: the encoder's token ids,
/// the style's index (`Style::ALL`), the level and the line's fold — what
/// `scripts/train_encoder.py` fine-tunes on.
pub fn token_export(encoder: &MiniLmEmbedder, corpus: &[Example], folds: usize) -> String {
    let mut out = String::new();
    for (i, e) in corpus.iter().enumerate() {
        let line = serde_json::json!({
            "ids": encoder.tokens(&e.text),
            "style": e.style.index(),
            "level": e.level,
            "fold": fold_of(e, i, folds),
        });
        out.push_str(&line.to_string());
        out.push('\n');
    }
    out
}

/// The encoder a training run embeds the corpus with, and what ties it to
/// the head: the base file's sha256 and, for a fine-tuned encoder, the
/// adapter's sha256 and its out-of-fold probabilities — refused unless they
/// were made from this corpus's tokens, by this adapter, and llama.cpp
/// embeds the corpus's first line as the training script did.
pub struct TrainingEncoder {
    pub encoder: MiniLmEmbedder,
    pub encoder_sha256: String,
    pub adapter_sha256: Option<String>,
    pub out_of_fold: Option<EncoderOutOfFold>,
}

pub fn training_encoder(
    base: &Path,
    config: &TrainConfig,
    corpus: &[Example],
) -> Result<TrainingEncoder, UnderstandingError> {
    let encoder_sha256 = sha256_file(base)?;
    let encoder = open_understanding_encoder(base, config)?;
    let (Some(name), Some(oof_file)) = (&config.encoder_lora, &config.encoder_oof) else {
        return Ok(TrainingEncoder {
            encoder,
            encoder_sha256,
            adapter_sha256: None,
            out_of_fold: None,
        });
    };
    let adapter = encoder_adapter_path(name);
    let adapter_sha256 = sha256_file(&adapter)?;
    let oof_path = Path::new(oof_file);
    let shown = oof_path.display().to_string();
    let text = std::fs::read_to_string(oof_path).map_err(|e| UnderstandingError::Head {
        path: shown.clone(),
        why: e.to_string(),
    })?;
    let oof = EncoderOutOfFold::parse(&shown, &text)?;
    let retrain =
        "rerun `drivetune train understanding --export-tokens` and scripts/train_encoder.py";
    let tokens_sha256 = format!(
        "{:x}",
        Sha256::digest(token_export(&encoder, corpus, config.folds).as_bytes())
    );
    if oof.tokens_sha256 != tokens_sha256 {
        return Err(UnderstandingError::Mismatch {
            why: format!("{shown} was made from another corpus or tokeniser; {retrain}"),
        });
    }
    if oof.adapter_sha256 != adapter_sha256 {
        return Err(UnderstandingError::Mismatch {
            why: format!(
                "{shown} belongs to another adapter than {}; {retrain}",
                adapter.display()
            ),
        });
    }
    if let Some(first) = corpus.first() {
        let got = crate::policy::SentenceEncoder::encode(&encoder, &first.text)
            .map_err(UnderstandingError::Encoder)?;
        let c = crate::policy::understanding::cosine(&got, &oof.check_embedding);
        if c < config.probe_min_cosine {
            return Err(UnderstandingError::Mismatch {
                why: format!(
                    "llama.cpp embeds the corpus's first line through {} unlike the training script (cosine {c:.4})",
                    adapter.display()
                ),
            });
        }
    }
    Ok(TrainingEncoder {
        encoder,
        encoder_sha256,
        adapter_sha256: Some(adapter_sha256),
        out_of_fold: Some(oof),
    })
}

/// The learned understanding stage: the shipped head on the encoder at `path`.
pub fn open_understanding(path: &Path) -> Result<Understanding, UnderstandingError> {
    open_understanding_with(path, HeadFile::shipped()?)
}

/// `head` on the MiniLM encoder at `path` (refused when they do not match).
pub fn open_understanding_with(
    path: &Path,
    head: HeadFile,
) -> Result<Understanding, UnderstandingError> {
    let encoder = open_understanding_encoder(path, &head.provenance.config)?;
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

/// What an evaluation may set differently from assets/llm/model.toml.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LlmOverrides {
    /// The decision budget, ms (to measure what the model answers rather
    /// than how often it is late).
    pub budget_ms: Option<u64>,
    /// How many labelled examples the prompt shows (few-shot), in whichever
    /// mode the model answers.
    pub few_shot: Option<usize>,
}

/// The language model of assets/llm/model.toml in `mode`, with the settings
/// `overrides` names replaced.
pub fn open_language_model(
    mode: OutputMode,
    ranges: Ranges,
    overrides: LlmOverrides,
) -> Result<LlmPolicy, LlmError> {
    let mut cfg = LlmConfig::shipped().map_err(|e| LlmError::Load {
        path: crate::assets::LLM.0.to_string(),
        why: e.to_string(),
    })?;
    cfg.use_mode(mode);
    if let Some(b) = overrides.budget_ms {
        cfg.budget_ms = b;
    }
    if let Some(k) = overrides.few_shot {
        cfg.show_examples(k);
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
