//! `drivetune transcribe`: a WAV file (or a few seconds of the microphone)
//! through the same speech path the screen's push-to-talk uses.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use drivetune_speech::{
    Audio, Microphone, SpeechConfig, Transcript, WhisperProcess, input_devices, load_wav,
};

#[derive(Args)]
pub struct TranscribeArgs {
    /// A WAV file: 8/16/24/32-bit integer or 32-bit float PCM, any rate, any channels.
    #[arg(required_unless_present_any = ["mic", "list_devices"])]
    file: Option<PathBuf>,
    /// Record from the microphone instead, for --seconds.
    #[arg(long, conflicts_with = "file")]
    mic: bool,
    /// How long --mic records.
    #[arg(long, default_value_t = 4.0)]
    seconds: f64,
    /// The input device (a part of its name); default: the system's default input.
    #[arg(long, value_name = "NAME")]
    device: Option<String>,
    /// List the input devices and exit.
    #[arg(long)]
    list_devices: bool,
    /// A whisper.cpp ggml model (default: models/ggml-tiny.en.bin, from assets/speech/speech.toml).
    #[arg(long, value_name = "PATH")]
    model: Option<PathBuf>,
    /// Spoken language, a whisper code (`en`, `de`, ...; default from assets/speech/speech.toml).
    /// tiny.en knows English only; a multilingual model takes the others.
    #[arg(long, value_name = "CODE")]
    language: Option<String>,
    /// One JSON object: text, segments with confidence, timing.
    #[arg(long)]
    json: bool,
}

/// What `--help` says about speech on this machine: whether the model is
/// there and whether there is a microphone.
pub fn status_line() -> String {
    let model = SpeechConfig::shipped().map(|c| c.model_path());
    let model = match model {
        Ok(p) if p.is_file() => format!("model {}", p.display()),
        Ok(p) => format!(
            "model {} missing (python3 scripts/fetch_models.py whisper)",
            p.display()
        ),
        Err(e) => e.to_string(),
    };
    let devices = input_devices();
    let mic = match devices.iter().find(|d| d.is_default).or(devices.first()) {
        Some(d) => format!("microphone {}", d.name),
        None => "no microphone found".to_string(),
    };
    format!("Speech on this machine: {model}; {mic}. Typed instructions always work.")
}

fn log_file(data_dir: &Path) -> PathBuf {
    data_dir.join("logs").join("whisper.log")
}

/// Starts the speech process (its log beside ours).
pub fn spawn(
    config: &SpeechConfig,
    model: Option<&Path>,
    data_dir: &Path,
) -> Result<WhisperProcess> {
    let _ = std::fs::create_dir_all(data_dir.join("logs"));
    Ok(WhisperProcess::spawn(
        config,
        model,
        Some(&log_file(data_dir)),
    )?)
}

pub fn run(args: TranscribeArgs, data_dir: &Path) -> Result<()> {
    let mut config = SpeechConfig::shipped()?;
    if let Some(language) = &args.language {
        if !(2..=3).contains(&language.len()) || !language.chars().all(|c| c.is_ascii_lowercase()) {
            bail!("--language {language:?}: give a whisper language code such as en or de");
        }
        config.language = language.clone();
    }
    if args.list_devices {
        let devices = input_devices();
        if devices.is_empty() {
            println!("no input devices (no microphone); typed instructions work");
        }
        for d in devices {
            println!(
                "{}{}",
                d.name,
                if d.is_default { "  (default)" } else { "" }
            );
        }
        return Ok(());
    }
    let (audio, source) = if args.mic {
        if !(0.2..=config.max_utterance_s).contains(&args.seconds) {
            bail!(
                "--seconds {} is outside 0.2..{} (assets/speech/speech.toml max_utterance_s)",
                args.seconds,
                config.max_utterance_s
            );
        }
        let mic = Microphone::open(args.device.as_deref(), &config)?;
        eprintln!(
            "recording {:.1} s from {} ({})",
            args.seconds,
            mic.device_name(),
            mic.native_format()
        );
        mic.start();
        std::thread::sleep(Duration::from_secs_f64(args.seconds));
        let (audio, _) = mic.stop()?;
        let source =
            serde_json::json!({"microphone": mic.device_name(), "native": mic.native_format()});
        (audio, source)
    } else {
        let path = args.file.as_deref().context("a WAV file or --mic")?;
        let wav = load_wav(path, &config)?;
        if wav.truncated {
            tracing::warn!(
                "{}: shorter than its header says; using what is there",
                path.display()
            );
        }
        let source = serde_json::json!({
            "file": path.display().to_string(),
            "rate_hz": wav.source_rate_hz,
            "channels": wav.source_channels,
            "format": wav.source_format,
            "truncated": wav.truncated,
        });
        (wav.audio, source)
    };
    let mut process = spawn(&config, args.model.as_deref(), data_dir)?;
    let transcript = process.transcribe(&audio)?;
    print(&transcript, &audio, source, process.model(), args.json);
    Ok(())
}

fn print(t: &Transcript, audio: &Audio, source: serde_json::Value, model: &str, json: bool) {
    let mut out = std::io::stdout().lock();
    if json {
        let mut value = serde_json::to_value(t).unwrap_or_default();
        if let Some(map) = value.as_object_mut() {
            map.insert("source".into(), source);
            map.insert("model".into(), model.into());
        }
        let _ = writeln!(out, "{value}");
        return;
    }
    let _ = writeln!(
        out,
        "{}",
        if t.text.is_empty() {
            "(no words)"
        } else {
            &t.text
        }
    );
    let _ = writeln!(
        out,
        "confidence {:.2} · {:.1} s of audio ({:.1} s speech, {} Hz in) · {:.2} s (real-time factor {:.2})",
        t.confidence,
        t.audio_s,
        t.speech_s,
        audio.rate_hz,
        t.elapsed_ms / 1000.0,
        t.real_time_factor
    );
}
