//! Push-to-talk speech for drivetune: the microphone (cpal) or a WAV file ->
//! 16 kHz mono -> whisper.cpp -> the instruction I. The paper turns the
//! passenger's spoken words into I with a local Whisper model; so do we.
//!
//! whisper.cpp runs in its own process (`drivetune-whisper`, the sibling
//! crate): linked into one binary with llama.cpp, the two copies of ggml
//! collide (`duplicate symbol: gguf_type_size`). This crate is everything
//! around it — capture, decoding, resampling, trimming — and the client that
//! speaks to that process ([`WhisperProcess`]).

mod audio;
mod capture;
mod client;
pub mod protocol;
mod transcript;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use audio::{
    Audio, WavAudio, decode_wav, downmix, level_dbfs, load_wav, resample, trim_silence,
};
pub use capture::{CaptureBuffer, InputDevice, Microphone, input_devices, quiet_stderr};
pub use client::{WhisperProcess, whisper_binary};
pub use transcript::{
    Prepared, Segment, Transcript, keep_spoken_words, normalised_words, prepare, word_error_rate,
};

const SPEECH_TOML: &str = include_str!("../../assets/speech/speech.toml");

/// `assets/speech/speech.toml`; each number's source is written there.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeechConfig {
    pub sample_rate_hz: u32,
    pub max_utterance_s: f64,
    pub max_file_s: f64,
    pub min_speech_s: f64,
    pub trim_frame_ms: u32,
    pub trim_floor_dbfs: f32,
    pub trim_below_peak_db: f32,
    pub trim_pad_ms: u32,
    pub language: String,
    pub model: String,
    pub threads: i32,
    pub no_speech_threshold: f32,
    pub encoder_margin_s: f64,
}

impl SpeechConfig {
    /// The shipped `assets/speech/speech.toml` (compiled in).
    pub fn shipped() -> Result<SpeechConfig, SpeechError> {
        toml::from_str(SPEECH_TOML).map_err(|e| SpeechError::Config {
            why: format!("assets/speech/speech.toml: {e}"),
        })
    }

    /// `$DRIVETUNE_MODELS/<model>`, else `models/<model>`.
    pub fn model_path(&self) -> PathBuf {
        models_dir().join(&self.model)
    }

    /// Threads for whisper.cpp: the configured number, or the machine's
    /// cores up to 8 (as for the language model).
    pub fn threads(&self) -> i32 {
        if self.threads > 0 {
            return self.threads;
        }
        default_threads()
    }
}

/// Threads for inference: the machine's cores, at most 8 (our choice: beyond
/// that small models gain nothing and the control loop loses a core).
pub fn default_threads() -> i32 {
    std::thread::available_parallelism().map_or(2, |n| n.get().min(8)) as i32
}

/// Where model files live: `$DRIVETUNE_MODELS`; else `./models` when the
/// working directory has one; else the `models/` of the checkout this binary
/// was built from, so `drivetune` run from any directory finds what
/// `scripts/fetch_models.py` fetched; else `./models` (and the messages name it).
pub fn models_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("DRIVETUNE_MODELS") {
        return PathBuf::from(dir);
    }
    let local = PathBuf::from("models");
    if local.is_dir() {
        return local;
    }
    let built = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    if built.is_dir() {
        return built;
    }
    local
}

/// Every way speech can fail, each with a message a passenger can act on.
/// Serialisable: the whisper process sends its errors back in this form.
#[derive(Debug, Clone, Error, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SpeechError {
    #[error("{why}")]
    Config { why: String },
    #[error("{path}: not a readable WAV file ({why})")]
    Wav { path: String, why: String },
    #[error("{path}: the WAV file holds no audio")]
    Empty { path: String },
    #[error(
        "the audio is {seconds:.1} s long; the limit is {limit_s:.0} s (assets/speech/speech.toml)"
    )]
    TooLong { seconds: f64, limit_s: f64 },
    #[error("only {seconds:.2} s of sound; too short to hold a word (at least {min_s:.2} s)")]
    TooShort { seconds: f64, min_s: f64 },
    #[error("no speech heard (the loudest moment was {peak_dbfs:.0} dBFS)")]
    NoSpeech { peak_dbfs: f32 },
    #[error("resampling {from_hz} Hz -> {to_hz} Hz: {why}")]
    Resample {
        from_hz: u32,
        to_hz: u32,
        why: String,
    },
    #[error(
        "speech model {path} is missing (run `python3 scripts/fetch_models.py whisper`, or pass --model PATH to a whisper.cpp ggml file)"
    )]
    ModelMissing { path: String },
    #[error("speech model {path}: {why}")]
    ModelLoad { path: String, why: String },
    #[error("the speech process: {why}")]
    Process { why: String },
    #[error("transcription failed: {why}")]
    Transcribe { why: String },
    #[error("no microphone: {why}; type the instruction instead")]
    NoMicrophone { why: String },
    #[error("microphone {device}: {why}")]
    Microphone { device: String, why: String },
}
