//! llama.cpp in this process: one backend, initialised once, whose logs go to
//! our tracing log file instead of the terminal the screen draws on.

mod answer;
mod compact;
mod examples;
mod policy;

use std::sync::OnceLock;

pub use answer::{OutputMode, grammar};
pub use compact::answer_text as compact_answer;
pub(crate) use compact::parse as parse_compact_answer;
pub use policy::{LlmConfig, LlmError, LlmPolicy, StageTiming};

use llama_cpp_2::llama_backend::LlamaBackend;

static BACKEND: OnceLock<Result<LlamaBackend, String>> = OnceLock::new();

/// The process-wide llama.cpp backend (llama.cpp allows one).
pub fn backend() -> Result<&'static LlamaBackend, String> {
    BACKEND
        .get_or_init(|| {
            llama_cpp_2::send_logs_to_tracing(llama_cpp_2::LogOptions::default());
            LlamaBackend::init().map_err(|e| format!("llama.cpp backend: {e}"))
        })
        .as_ref()
        .map_err(Clone::clone)
}

// Where model files live (`$DRIVETUNE_MODELS`, else `./models`) and how many
// threads inference takes: one definition for every model the project loads,
// the speech crate's (it cannot depend on this crate).
pub use drivetune_speech::{default_threads, models_dir};

/// A file the project ships (an adapter) under `shipped_dir`, which a file of
/// the same name in the models folder replaces: the models folder's, else the
/// shipped one, else (to be reported missing) the models folder's.
pub fn models_or_shipped(name: &str, shipped_dir: &str) -> std::path::PathBuf {
    let in_models = models_dir().join(name);
    let shipped = std::path::Path::new(shipped_dir).join(name);
    if !in_models.is_file() && shipped.is_file() {
        shipped
    } else {
        in_models
    }
}
