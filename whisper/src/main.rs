//! `drivetune-whisper --model PATH [--language en] [--threads N]`: the speech
//! process. Loads the model, says `ready` on stdout, then answers each
//! request (see `drivetune_speech::protocol`) until its input ends. Logs go
//! to stderr, which the parent points at its log file.

use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use drivetune_speech::SpeechError;
use drivetune_speech::protocol::{self, Reply};
use drivetune_whisper::Transcriber;

struct Args {
    model: PathBuf,
    language: String,
    threads: i32,
    no_speech_threshold: f32,
    encoder_margin_s: f64,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args {
        model: PathBuf::new(),
        language: "en".into(),
        threads: 2,
        no_speech_threshold: 0.6,
        encoder_margin_s: 10.0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--model" => args.model = PathBuf::from(value()?),
            "--language" => args.language = value()?,
            "--threads" => {
                args.threads = value()?.parse().map_err(|e| format!("--threads: {e}"))?
            }
            "--no-speech-threshold" => {
                args.no_speech_threshold = value()?
                    .parse()
                    .map_err(|e| format!("--no-speech-threshold: {e}"))?
            }
            "--encoder-margin-s" => {
                args.encoder_margin_s = value()?
                    .parse()
                    .map_err(|e| format!("--encoder-margin-s: {e}"))?
            }
            "-h" | "--help" => {
                return Err("usage: drivetune-whisper --model PATH [--language en] [--threads N] \
                            [--no-speech-threshold P] [--encoder-margin-s S]\n(started by drivetune; speaks JSON lines + f32 samples on stdin/stdout)"
                    .into());
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if args.model.as_os_str().is_empty() {
        return Err("--model PATH is required".into());
    }
    Ok(args)
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DRIVETUNE_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .init();
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut input = BufReader::new(std::io::stdin().lock());
    let started = Instant::now();
    let loaded = Transcriber::load(
        &args.model,
        &args.language,
        args.threads,
        args.no_speech_threshold,
        args.encoder_margin_s,
    );
    let mut transcriber = match loaded {
        Ok(t) => t,
        Err(e) => {
            tracing::error!("{e}");
            let _ = protocol::write_line(&mut out, &Reply::Error(e));
            return ExitCode::FAILURE;
        }
    };
    let load_ms = started.elapsed().as_secs_f64() * 1000.0;
    tracing::info!(model = transcriber.model(), load_ms, "speech model loaded");
    let ready = Reply::Ready {
        model: transcriber.model().to_string(),
        load_ms,
    };
    if protocol::write_line(&mut out, &ready).is_err() {
        return ExitCode::FAILURE;
    }
    loop {
        let reply = match protocol::read_audio(&mut input) {
            Ok(None) => return ExitCode::SUCCESS,
            Ok(Some(samples)) => {
                let started = Instant::now();
                match transcriber.segments(&samples) {
                    Ok(segments) => Reply::Segments {
                        segments,
                        transcribe_ms: started.elapsed().as_secs_f64() * 1000.0,
                    },
                    Err(e) => Reply::Error(e),
                }
            }
            // A broken request leaves the stream out of step: answer and stop.
            Err(e) => {
                tracing::error!("{e}");
                let _ = protocol::write_line(&mut out, &Reply::Error(e));
                return ExitCode::FAILURE;
            }
        };
        if let Reply::Error(SpeechError::Transcribe { why }) = &reply {
            tracing::warn!("transcription failed: {why}");
        }
        if protocol::write_line(&mut out, &reply).is_err() {
            return ExitCode::FAILURE;
        }
    }
}
