//! all-MiniLM-L6-v2 as a GGUF through llama.cpp: the real sentence embedder,
//! used when its file is present (`scripts/fetch_models.py minilm` makes it).

use std::num::NonZeroU32;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use llama_cpp_2::context::params::{LlamaContextParams, LlamaPoolingType};
use llama_cpp_2::llama_batch::LlamaBatch;
use llama_cpp_2::model::params::LlamaModelParams;
use llama_cpp_2::model::{LlamaLoraAdapter, LlamaModel};
use llama_cpp_2::token::LlamaToken;

use super::embed::{EmbedError, Embedder, normalise};

/// BERT's position table: longer inputs are cut here.
const MAX_TOKENS: usize = 512;

/// The metadata key under which `scripts/fetch_models.py` records the
/// sha256 of the adapter it merged into an encoder's weights.
const MERGED_LORA_KEY: &str = "drivetune.merged_lora_sha256";

/// How a fine-tune of the encoder reaches its weights.
enum Lora {
    None,
    /// Applied by llama.cpp to every context; freed with the model.
    AtRunTime(Mutex<LlamaLoraAdapter>),
    /// Already added into the weights of the file that was loaded.
    Merged,
}

pub struct MiniLmEmbedder {
    /// A LoRA fine-tune of the encoder (the understanding stage's).
    lora: Lora,
    model: LlamaModel,
    path: String,
    dim: usize,
    threads: i32,
}

impl MiniLmEmbedder {
    /// `$DRIVETUNE_MODELS/all-MiniLM-L6-v2.gguf`, else `models/all-MiniLM-L6-v2.gguf`.
    pub fn default_path() -> PathBuf {
        crate::llm::models_dir().join("all-MiniLM-L6-v2.gguf")
    }

    pub fn open(path: &Path) -> Result<MiniLmEmbedder, EmbedError> {
        let shown = path.display().to_string();
        if !path.is_file() {
            return Err(EmbedError::MissingModel { path: shown });
        }
        let backend = crate::llm::backend().map_err(|why| EmbedError::Model {
            path: shown.clone(),
            why,
        })?;
        let model = LlamaModel::load_from_file(backend, path, &LlamaModelParams::default())
            .map_err(|e| EmbedError::Model {
                path: shown.clone(),
                why: e.to_string(),
            })?;
        let dim = usize::try_from(model.n_embd()).unwrap_or(0);
        if dim == 0 {
            return Err(EmbedError::Model {
                path: shown,
                why: "the model reports no embedding width".into(),
            });
        }
        Ok(MiniLmEmbedder {
            lora: Lora::None,
            model,
            path: shown,
            dim,
            threads: crate::llm::default_threads(),
        })
    }

    /// The same encoder with a LoRA adapter (trained on this base by
    /// `scripts/train_encoder.py`). Its vectors are not the base encoder's,
    /// so it names itself apart and no memory table takes them.
    pub fn with_adapter(mut self, path: &Path) -> Result<MiniLmEmbedder, EmbedError> {
        let shown = path.display().to_string();
        if !path.is_file() {
            return Err(EmbedError::MissingModel { path: shown });
        }
        let adapter = self
            .model
            .lora_adapter_init(path)
            .map_err(|e| EmbedError::Model {
                path: shown,
                why: format!("{e} (a LoRA for another encoder?)"),
            })?;
        self.lora = Lora::AtRunTime(Mutex::new(adapter));
        Ok(self)
    }

    /// Where `scripts/fetch_models.py minilm` writes the encoder at `base`
    /// with `adapter` merged into its weights: beside it, named after both.
    pub fn merged_path(base: &Path, adapter: &Path) -> PathBuf {
        let stem = |p: &Path| {
            p.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        base.with_file_name(format!("{}+{}.gguf", stem(base), stem(adapter)))
    }

    /// The encoder with `adapter` already merged into its weights, from the
    /// file at `merged`. Why: llama.cpp applies an adapter at run time as
    /// two more matmuls and an add on each projection, which on a short
    /// request costs 10-40 % of a decision (session 41, 2 cores, `cargo
    /// bench --bench policy -- learned`: criterion centre 18.4 -> 11.2-15.3
    /// ms, p99 21.2-23.0 -> 17.7-19.6 ms), for embeddings equal to a cosine
    /// of 0.9999998. Refused when
    /// the file is missing or was merged from another adapter than the one
    /// at `adapter` (its sha256 is recorded in the file).
    pub fn open_merged(merged: &Path, adapter: &Path) -> Result<MiniLmEmbedder, EmbedError> {
        let shown = merged.display().to_string();
        let want = sha256_hex(adapter).map_err(|e| EmbedError::Model {
            path: adapter.display().to_string(),
            why: e.to_string(),
        })?;
        let mut encoder = MiniLmEmbedder::open(merged)?;
        match encoder.model.meta_val_str(MERGED_LORA_KEY) {
            Ok(got) if got == want => {
                encoder.lora = Lora::Merged;
                Ok(encoder)
            }
            Ok(got) => Err(EmbedError::Model {
                path: shown,
                why: format!(
                    "merged from another adapter (sha256 {}…) than {} ({}…); \
                     `python3 scripts/fetch_models.py minilm` merges it again",
                    got.get(..12).unwrap_or(&got),
                    adapter.display(),
                    &want[..12]
                ),
            }),
            Err(_) => Err(EmbedError::Model {
                path: shown,
                why: format!("records no {MERGED_LORA_KEY}: not a merged encoder"),
            }),
        }
    }

    /// Whether a fine-tune was merged into the loaded weights.
    pub fn is_merged(&self) -> bool {
        matches!(self.lora, Lora::Merged)
    }

    /// The token ids the encoder reads for `text` ([CLS] ... [SEP], cut to
    /// BERT's 512 positions), as training scripts must see them.
    pub fn tokens(&self, text: &str) -> Vec<i32> {
        self.llama_tokens(text).iter().map(|t| t.0).collect()
    }

    fn llama_tokens(&self, text: &str) -> Vec<LlamaToken> {
        let mut tokens = self.model.vocab().tokenize(text.as_bytes(), true, false);
        if tokens.len() > MAX_TOKENS {
            // Keep [CLS] ... and the closing [SEP].
            let sep = tokens[tokens.len() - 1];
            tokens.truncate(MAX_TOKENS - 1);
            tokens.push(sep);
        }
        tokens
    }
}

impl Embedder for MiniLmEmbedder {
    fn name(&self) -> &str {
        // A merged file and the adapter at run time give the same vectors
        // (to a cosine of 0.99999), so they share a name.
        match self.lora {
            Lora::None => "all-MiniLM-L6-v2",
            Lora::AtRunTime(_) | Lora::Merged => "all-MiniLM-L6-v2+lora",
        }
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let fail = |why: String| EmbedError::Failed(format!("{}: {why}", self.path));
        let backend = crate::llm::backend().map_err(fail)?;
        let tokens = self.llama_tokens(text);
        let n = NonZeroU32::new(MAX_TOKENS as u32);
        let params = LlamaContextParams::default()
            .with_n_ctx(n)
            .with_n_batch(MAX_TOKENS as u32)
            .with_n_ubatch(MAX_TOKENS as u32)
            .with_embeddings(true)
            .with_pooling_type(LlamaPoolingType::Mean)
            .with_n_threads(self.threads)
            .with_n_threads_batch(self.threads);
        let mut ctx = self
            .model
            .new_context(backend, params)
            .map_err(|e| fail(e.to_string()))?;
        if let Lora::AtRunTime(adapter) = &self.lora {
            let mut adapter = adapter
                .lock()
                .map_err(|_| fail("the LoRA adapter is poisoned".into()))?;
            ctx.lora_adapter_set(&mut adapter, 1.0)
                .map_err(|e| fail(format!("setting the LoRA adapter: {e}")))?;
        }
        let mut batch = LlamaBatch::new(MAX_TOKENS, 1);
        batch
            .add_sequence(&tokens, 0, true)
            .map_err(|e| fail(e.to_string()))?;
        ctx.encode(&mut batch).map_err(|e| fail(e.to_string()))?;
        let mut v = ctx
            .embeddings_seq_ith(0)
            .map_err(|e| fail(e.to_string()))?
            .to_vec();
        if v.len() != self.dim || v.iter().any(|x| !x.is_finite()) {
            return Err(fail(format!("bad embedding of {} values", v.len())));
        }
        normalise(&mut v);
        Ok(v)
    }
}

/// The learned understanding stage reads requests through the same encoder.
impl crate::policy::SentenceEncoder for MiniLmEmbedder {
    fn name(&self) -> &str {
        Embedder::name(self)
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn encode(&self, text: &str) -> Result<Vec<f32>, String> {
        self.embed(text).map_err(|e| e.to_string())
    }
}

/// A file's sha256 in hex, read in pieces (the encoder is 46 MB): what a
/// merged encoder records of its adapter, and what the head's provenance
/// records of its corpus, encoder and adapter (`onboard::sha256_file`).
pub fn sha256_hex(path: &Path) -> std::io::Result<String> {
    use sha2::{Digest, Sha256};
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h)?;
    Ok(format!("{:x}", h.finalize()))
}
