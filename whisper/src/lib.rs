//! whisper.cpp through whisper-rs, alone in its process: llama.cpp's ggml
//! and whisper.cpp's collide when both are linked into one binary, so the
//! main program runs this one as a child (see `drivetune_speech::protocol`).

use std::path::Path;
use std::sync::Once;
use std::time::Instant;

use drivetune_speech::{
    Audio, Prepared, Segment, SpeechConfig, SpeechError, Transcript, keep_spoken_words, prepare,
};
use whisper_rs::{
    FullParams, SamplingStrategy, WhisperContext, WhisperContextParameters, WhisperState,
};

static LOGS_TO_TRACING: Once = Once::new();

/// whisper.cpp (and its ggml) print to stderr by default; send both to the
/// log instead.
fn route_logs() {
    LOGS_TO_TRACING.call_once(whisper_rs::install_logging_hooks);
}

/// The encoder's context in frames (whisper's 1500 = 30 s, 50 a second):
/// the utterance plus `margin_s` (see `encoder_margin_s` in
/// assets/speech/speech.toml); 0 (whisper's full window) when that reaches 30 s.
fn audio_context(samples: usize, margin_s: f64) -> i32 {
    const FRAMES_PER_SECOND: f64 = 50.0;
    const FULL: f64 = 1500.0;
    let needed = (samples as f64 / 16_000.0 + margin_s.max(0.0)) * FRAMES_PER_SECOND;
    if needed >= FULL {
        0
    } else {
        needed.ceil() as i32
    }
}

/// One loaded model and its decoding state.
pub struct Transcriber {
    state: WhisperState,
    eot: i32,
    language: String,
    threads: i32,
    no_speech_threshold: f32,
    encoder_margin_s: f64,
    model: String,
}

impl Transcriber {
    /// Loads a whisper.cpp ggml model.
    pub fn load(
        path: &Path,
        language: &str,
        threads: i32,
        no_speech_threshold: f32,
        encoder_margin_s: f64,
    ) -> Result<Transcriber, SpeechError> {
        route_logs();
        let shown = path.display().to_string();
        if !path.is_file() {
            return Err(SpeechError::ModelMissing { path: shown });
        }
        let load_error = |why: String| SpeechError::ModelLoad {
            path: shown.clone(),
            why,
        };
        let mut magic = [0u8; 4];
        std::io::Read::read_exact(
            &mut std::fs::File::open(path).map_err(|e| load_error(e.to_string()))?,
            &mut magic,
        )
        .map_err(|e| load_error(format!("cannot read its header: {e}")))?;
        // Check the ggml magic ("lmgg" on disk) first, so a wrong file is a
        // clear error rather than whatever whisper.cpp's loader makes of it.
        if &magic != b"lmgg" {
            return Err(load_error(
                "not a whisper.cpp ggml model (bad magic; a GGUF or PyTorch file will not do)"
                    .into(),
            ));
        }
        let mut params = WhisperContextParameters::default();
        params.use_gpu(false);
        let context =
            WhisperContext::new_with_params(path, params).map_err(|e| load_error(e.to_string()))?;
        let state = context
            .create_state()
            .map_err(|e| load_error(format!("creating its state: {e}")))?;
        Ok(Transcriber {
            eot: context.token_eot(),
            state,
            language: language.to_string(),
            threads,
            no_speech_threshold,
            encoder_margin_s,
            model: shown,
        })
    }

    /// The shipped configuration's model, language and threads (or `model`).
    pub fn from_config(
        config: &SpeechConfig,
        model: Option<&Path>,
    ) -> Result<Transcriber, SpeechError> {
        let path = model.map_or_else(|| config.model_path(), Path::to_path_buf);
        Transcriber::load(
            &path,
            &config.language,
            config.threads(),
            config.no_speech_threshold,
            config.encoder_margin_s,
        )
    }

    pub fn model(&self) -> &str {
        &self.model
    }

    /// Whisper over prepared 16 kHz mono samples: the segments that hold words.
    pub fn segments(&mut self, samples: &[f32]) -> Result<Vec<Segment>, SpeechError> {
        let fail = |e: whisper_rs::WhisperError| SpeechError::Transcribe { why: e.to_string() };
        let mut params = FullParams::new(SamplingStrategy::Greedy { best_of: 1 });
        params.set_n_threads(self.threads);
        params.set_language(Some(self.language.as_str()));
        params.set_no_context(true); // each utterance stands alone
        params.set_suppress_blank(true);
        params.set_suppress_nst(true);
        params.set_print_special(false);
        params.set_print_progress(false);
        params.set_print_realtime(false);
        params.set_print_timestamps(false);
        params.set_audio_ctx(audio_context(samples.len(), self.encoder_margin_s));
        self.state.full(params, samples).map_err(fail)?;
        let mut segments = Vec::new();
        for segment in self.state.as_iter() {
            let no_speech = segment.no_speech_probability();
            let text = keep_spoken_words(&segment.to_str_lossy().map_err(fail)?);
            if text.is_empty() || no_speech > self.no_speech_threshold {
                continue;
            }
            let probabilities: Vec<f32> = (0..segment.n_tokens())
                .filter_map(|i| segment.get_token(i))
                .filter(|t| t.token_id() < self.eot)
                .map(|t| t.token_probability())
                .collect();
            let confidence = if probabilities.is_empty() {
                0.0
            } else {
                probabilities.iter().sum::<f32>() / probabilities.len() as f32
            };
            segments.push(Segment {
                text,
                // whisper.cpp's timestamps are in centiseconds.
                start_s: segment.start_timestamp() as f64 / 100.0,
                end_s: segment.end_timestamp() as f64 / 100.0,
                confidence,
                no_speech_probability: no_speech,
            });
        }
        Ok(segments)
    }

    /// In-process transcription (benchmarks, this crate's tests): the same
    /// preparation as the client's.
    pub fn transcribe(
        &mut self,
        audio: &Audio,
        config: &SpeechConfig,
    ) -> Result<Transcript, SpeechError> {
        let started = Instant::now();
        let prepared: Prepared = prepare(audio, config)?;
        let segments = self.segments(&prepared.samples)?;
        let ms = started.elapsed().as_secs_f64() * 1000.0;
        Ok(Transcript::assemble(
            segments,
            &prepared,
            &self.language,
            ms,
            ms,
        ))
    }
}
