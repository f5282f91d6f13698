//! Real-time factor of whisper tiny.en on a 3 s utterance (the first 3 s of
//! jfk.wav), in this process and through the speech process the main
//! binary uses, plus the process's peak memory. Needs
//! `python3 scripts/fetch_models.py whisper jfk`; without the files it says so
//! and measures nothing.
//!
//!     cargo bench -p drivetune-whisper --bench transcribe

use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use drivetune_speech::{Audio, SpeechConfig, WhisperProcess, load_wav};
use drivetune_whisper::Transcriber;

fn models() -> PathBuf {
    std::env::var_os("DRIVETUNE_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models"))
}

fn peak_rss_mb(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn bench(c: &mut Criterion) {
    let config = SpeechConfig::shipped().expect("speech config");
    let model = models().join(&config.model);
    let wav = models().join("jfk.wav");
    if !model.is_file() || !wav.is_file() {
        eprintln!(
            "transcribe bench: {} or {} missing; run `python3 scripts/fetch_models.py whisper jfk`",
            model.display(),
            wav.display()
        );
        return;
    }
    let jfk = load_wav(&wav, &config).expect("jfk.wav");
    let three_s = Audio {
        samples: jfk.audio.samples[..16_000 * 3].to_vec(),
        rate_hz: 16_000,
    };
    let mut group = c.benchmark_group("whisper_tiny_en_3s");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20));

    let mut local = Transcriber::from_config(&config, Some(&model)).expect("load");
    let t = local.transcribe(&three_s, &config).expect("transcribe");
    eprintln!(
        "3 s utterance -> {:?} (real-time factor {:.3})",
        t.text, t.real_time_factor
    );
    group.bench_function("in_process", |b| {
        b.iter(|| local.transcribe(&three_s, &config))
    });
    drop(local);

    let mut process = WhisperProcess::spawn(&config, Some(&model), None).expect("spawn");
    eprintln!(
        "speech process: model loaded in {:.0} ms",
        process.load_ms()
    );
    group.bench_function("speech_process", |b| {
        b.iter(|| process.transcribe(&three_s))
    });
    if let Some(mb) = peak_rss_mb(process.pid()) {
        eprintln!("speech process peak RSS: {mb:.0} MB");
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
