//! The client side of the speech process: spawns `drivetune-whisper`, waits
//! for its model to load, sends prepared audio, reads the segments back.

use std::io::{BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::Instant;

use super::protocol::{self, Reply};
use super::{Audio, SpeechConfig, SpeechError, Transcript, prepare};

pub const BINARY: &str = "drivetune-whisper";

/// Where the speech process's binary is: `$DRIVETUNE_WHISPER_BIN`, else
/// beside the running executable (or one folder up, for cargo's test
/// binaries in `target/*/deps/`), else on `PATH`.
pub fn whisper_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("DRIVETUNE_WHISPER_BIN") {
        return PathBuf::from(p);
    }
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(1).take(2) {
            let candidate = dir.join(BINARY);
            if candidate.is_file() {
                return candidate;
            }
        }
    }
    PathBuf::from(BINARY)
}

/// A running speech process with its model loaded.
pub struct WhisperProcess {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    config: SpeechConfig,
    model: String,
    load_ms: f64,
}

impl WhisperProcess {
    /// Starts the process and waits until its model is loaded. `log` receives
    /// the process's own log (whisper.cpp's included); without it, it is dropped.
    pub fn spawn(
        config: &SpeechConfig,
        model: Option<&Path>,
        log: Option<&Path>,
    ) -> Result<WhisperProcess, SpeechError> {
        let model = model.map_or_else(|| config.model_path(), Path::to_path_buf);
        if !model.is_file() {
            return Err(SpeechError::ModelMissing {
                path: model.display().to_string(),
            });
        }
        let binary = whisper_binary();
        let stderr = match log.and_then(|p| {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .ok()
        }) {
            Some(file) => Stdio::from(file),
            None => Stdio::null(),
        };
        let mut child = Command::new(&binary)
            .arg("--model")
            .arg(&model)
            .arg("--language")
            .arg(&config.language)
            .arg("--threads")
            .arg(config.threads().to_string())
            .arg("--no-speech-threshold")
            .arg(config.no_speech_threshold.to_string())
            .arg("--encoder-margin-s")
            .arg(config.encoder_margin_s.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| SpeechError::Process {
                why: format!(
                    "cannot start {} ({e}); build it with `cargo build --release --all-targets`, or set DRIVETUNE_WHISPER_BIN",
                    binary.display()
                ),
            })?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            return Err(SpeechError::Process {
                why: "no pipes to the speech process".into(),
            });
        };
        let mut stdout = BufReader::new(stdout);
        let first = protocol::read_line::<_, Reply>(&mut stdout);
        let (model, load_ms) = match first {
            Ok(Some(Reply::Ready { model, load_ms })) => (model, load_ms),
            Ok(Some(Reply::Error(e))) => {
                let _ = child.wait();
                return Err(e);
            }
            other => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(SpeechError::Process {
                    why: format!("did not start: {other:?}"),
                });
            }
        };
        Ok(WhisperProcess {
            child,
            stdin,
            stdout,
            config: config.clone(),
            model,
            load_ms,
        })
    }

    pub fn model(&self) -> &str {
        &self.model
    }

    pub fn load_ms(&self) -> f64 {
        self.load_ms
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Transcribes mono audio at any rate. Blocks for the model's time: call
    /// it off the screen and control threads.
    pub fn transcribe(&mut self, audio: &Audio) -> Result<Transcript, SpeechError> {
        let started = Instant::now();
        let prepared = prepare(audio, &self.config)?;
        protocol::write_audio(&mut self.stdin, &prepared.samples)?;
        let reply = protocol::read_line::<_, Reply>(&mut self.stdout)?;
        match reply {
            Some(Reply::Segments {
                segments,
                transcribe_ms,
            }) => Ok(Transcript::assemble(
                segments,
                &prepared,
                &self.config.language,
                transcribe_ms,
                started.elapsed().as_secs_f64() * 1000.0,
            )),
            Some(Reply::Error(e)) => Err(e),
            Some(Reply::Ready { .. }) => Err(SpeechError::Process {
                why: "answered a request with a second ready line".into(),
            }),
            None => {
                let status = self.child.try_wait().ok().flatten();
                Err(SpeechError::Process {
                    why: format!("ended during a transcription ({status:?})"),
                })
            }
        }
    }
}

impl Drop for WhisperProcess {
    fn drop(&mut self) {
        // Closing stdin ends the process; do not leave it behind if it hangs.
        let _ = self.stdin.flush();
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
