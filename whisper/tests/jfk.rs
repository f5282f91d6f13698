//! whisper tiny.en on the real clip, in this process and through the speech
//! process. Needs `python3 scripts/fetch_models.py whisper jfk`; with
//! DRIVETUNE_REQUIRE_MODELS set (CI), a missing file fails the test.

use std::path::PathBuf;

use drivetune_speech::{SpeechConfig, SpeechError, WhisperProcess, load_wav, word_error_rate};
use drivetune_whisper::Transcriber;

const JFK: &str = "And so my fellow Americans ask not what your country can do for you ask what you can do for your country.";

fn models() -> PathBuf {
    std::env::var_os("DRIVETUNE_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models"))
}

/// The model and the clip, or `None` (with a note) when they are not fetched.
fn fetched() -> Option<(PathBuf, PathBuf)> {
    let config = SpeechConfig::shipped().unwrap();
    let model = models().join(&config.model);
    let wav = models().join("jfk.wav");
    if model.is_file() && wav.is_file() {
        return Some((model, wav));
    }
    let msg = format!(
        "{} or {} missing: run `python3 scripts/fetch_models.py whisper jfk`",
        model.display(),
        wav.display()
    );
    assert!(
        std::env::var_os("DRIVETUNE_REQUIRE_MODELS").is_none(),
        "{msg}"
    );
    eprintln!("SKIPPED: {msg}");
    None
}

#[test]
fn tiny_en_transcribes_jfk_in_process() {
    let Some((model, wav)) = fetched() else {
        return;
    };
    let config = SpeechConfig::shipped().unwrap();
    let audio = load_wav(&wav, &config).unwrap();
    let mut t = Transcriber::from_config(&config, Some(&model)).unwrap();
    let out = t.transcribe(&audio.audio, &config).unwrap();
    let e = word_error_rate(JFK, &out.text);
    eprintln!(
        "in process: {:?} WER {e:.3} RTF {:.3}",
        out.text, out.real_time_factor
    );
    assert!(e <= 0.10, "WER {e}: {:?}", out.text);
    assert!(out.confidence > 0.5, "confidence {}", out.confidence);
    assert!((out.audio_s - 11.0).abs() < 0.1, "{}", out.audio_s);
    assert!(!out.segments.is_empty() && out.segments.iter().all(|s| s.end_s >= s.start_s));
}

#[test]
fn the_speech_process_transcribes_jfk_and_answers_again() {
    let Some((model, wav)) = fetched() else {
        return;
    };
    let config = SpeechConfig::shipped().unwrap();
    let audio = load_wav(&wav, &config).unwrap();
    let mut p = WhisperProcess::spawn(&config, Some(&model), None).unwrap();
    let first = p.transcribe(&audio.audio).unwrap();
    assert!(
        word_error_rate(JFK, &first.text) <= 0.10,
        "{:?}",
        first.text
    );
    // Errors travel back typed, and the process keeps serving.
    let silence = drivetune_speech::Audio {
        samples: vec![0.0; 16_000],
        rate_hz: 16_000,
    };
    assert!(matches!(
        p.transcribe(&silence),
        Err(SpeechError::NoSpeech { .. })
    ));
    let again = p.transcribe(&audio.audio).unwrap();
    assert_eq!(again.text, first.text);
}

#[test]
fn a_wrong_model_file_is_a_clear_error_from_the_process() {
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("ggml-fake.bin");
    std::fs::write(&fake, b"GGUF\x03\0\0\0 this is not whisper").unwrap();
    let config = SpeechConfig::shipped().unwrap();
    match WhisperProcess::spawn(&config, Some(&fake), None) {
        Err(SpeechError::ModelLoad { why, .. }) => assert!(why.contains("bad magic"), "{why}"),
        other => panic!("expected a load error, got {:?}", other.err()),
    }
    match WhisperProcess::spawn(&config, Some(&dir.path().join("none.bin")), None) {
        Err(e @ SpeechError::ModelMissing { .. }) => {
            assert!(e.to_string().contains("fetch_models.py whisper"), "{e}")
        }
        other => panic!("expected missing, got {:?}", other.err()),
    }
}
