//! all-MiniLM-L6-v2 as a GGUF through llama.cpp: the real sentence embedder,
//! used when its file is present (`scripts/fetch_models.py minilm` makes it).

use std::num::NonZeroU32;
use std::path::{Path, PathBuf};

use llama_cpp_2::context::params::{LlamaContextParams, LlamaPoolingType};
use llama_cpp_2::llama_batch::LlamaBatch;
use llama_cpp_2::model::LlamaModel;
use llama_cpp_2::model::params::LlamaModelParams;

use super::embed::{EmbedError, Embedder, normalise};

/// BERT's position table: longer inputs are cut here.
const MAX_TOKENS: usize = 512;

pub struct MiniLmEmbedder {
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
            model,
            path: shown,
            dim,
            threads: crate::llm::default_threads(),
        })
    }
}

impl Embedder for MiniLmEmbedder {
    fn name(&self) -> &str {
        "all-MiniLM-L6-v2"
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let fail = |why: String| EmbedError::Failed(format!("{}: {why}", self.path));
        let backend = crate::llm::backend().map_err(fail)?;
        let mut tokens = self.model.vocab().tokenize(text.as_bytes(), true, false);
        if tokens.len() > MAX_TOKENS {
            // Keep [CLS] ... and the closing [SEP].
            let sep = tokens[tokens.len() - 1];
            tokens.truncate(MAX_TOKENS - 1);
            tokens.push(sep);
        }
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
