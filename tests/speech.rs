//! Speech through the real binary: `drivetune transcribe` on bad and odd
//! WAVs, spoken commands synthesised with espeak-ng fed on into `ask`, and
//! whisper beside a loaded llama.cpp model. Needs
//! `python3 scripts/fetch_models.py whisper jfk smollm2` and espeak-ng (Debian).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{drivetune, fetched_model, json_output, skip_when_missing, take_the_cores};
use drivetune::domain::ScenarioKind;
use drivetune_speech::{normalised_words, word_error_rate};

const JFK: &str = "And so my fellow Americans ask not what your country can do for you ask what you can do for your country.";

/// A word without its inflection, so "lane" hears "lanes" and "accelerating"
/// hears "accelerate".
fn stem(w: &str) -> &str {
    for suffix in ["ing", "ed", "es", "s", "e"] {
        if w.len() > suffix.len() + 2
            && let Some(s) = w.strip_suffix(suffix)
        {
            return s;
        }
    }
    w
}

fn transcribe(tag: &str, wav: &Path) -> std::process::Output {
    drivetune(tag)
        .arg("transcribe")
        .arg(wav)
        .arg("--json")
        .output()
        .unwrap()
}

fn error_of(out: &std::process::Output) -> String {
    assert!(
        !out.status.success(),
        "expected an error, got {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn write_wav(path: &Path, spec: hound::WavSpec, samples: &[f32]) {
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for s in samples {
        match (spec.sample_format, spec.bits_per_sample) {
            (hound::SampleFormat::Float, _) => w.write_sample(*s).unwrap(),
            (hound::SampleFormat::Int, 8) => w.write_sample((s * 127.0) as i8).unwrap(),
            (hound::SampleFormat::Int, 16) => w.write_sample((s * 32_767.0) as i16).unwrap(),
            (hound::SampleFormat::Int, bits) => w
                .write_sample((s * ((1i64 << (bits - 1)) - 1) as f32) as i32)
                .unwrap(),
        }
    }
    w.finalize().unwrap();
}

fn spec(rate: u32, channels: u16, bits: u16, float: bool) -> hound::WavSpec {
    hound::WavSpec {
        channels,
        sample_rate: rate,
        bits_per_sample: bits,
        sample_format: if float {
            hound::SampleFormat::Float
        } else {
            hound::SampleFormat::Int
        },
    }
}

fn jfk_samples(wav: &Path) -> Vec<f32> {
    let mut r = hound::WavReader::open(wav).unwrap();
    r.samples::<i16>()
        .map(|s| f32::from(s.unwrap()) / 32_768.0)
        .collect()
}

#[test]
fn bad_audio_gets_a_clear_error_before_any_model_time() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name);

    write_wav(&p("empty.wav"), spec(16_000, 1, 16, false), &[]);
    assert!(error_of(&transcribe("speech", &p("empty.wav"))).contains("holds no audio"));

    let tone = |secs: f32| -> Vec<f32> {
        (0..(16_000.0 * secs) as usize)
            .map(|i| 0.4 * (i as f32 * 0.2).sin())
            .collect()
    };
    write_wav(&p("short.wav"), spec(16_000, 1, 16, false), &tone(0.1));
    assert!(error_of(&transcribe("speech", &p("short.wav"))).contains("too short"));

    write_wav(
        &p("silence.wav"),
        spec(16_000, 1, 16, false),
        &vec![0.0; 32_000],
    );
    assert!(error_of(&transcribe("speech", &p("silence.wav"))).contains("no speech heard"));

    write_wav(
        &p("ten_minutes.wav"),
        spec(8_000, 1, 8, false),
        &tone(600.0 / 2.0).repeat(2)[..8_000 * 600],
    );
    let err = error_of(&transcribe("speech", &p("ten_minutes.wav")));
    assert!(err.contains("limit is 300 s"), "{err}");

    std::fs::write(p("notes.wav"), "this is text, not audio").unwrap();
    assert!(error_of(&transcribe("speech", &p("notes.wav"))).contains("not a readable WAV"));
    let err = error_of(&transcribe("speech", &p("absent.wav")));
    assert!(err.contains("absent.wav"), "{err}");
}

#[test]
fn a_missing_model_names_the_fetch_command() {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("tone.wav");
    let tone: Vec<f32> = (0..16_000).map(|i| 0.4 * (i as f32 * 0.2).sin()).collect();
    write_wav(&wav, spec(16_000, 1, 16, false), &tone);
    let out = drivetune("speech")
        .args(["transcribe", "--model", "/nonexistent/ggml-x.bin"])
        .arg(&wav)
        .output()
        .unwrap();
    let err = error_of(&out);
    assert!(
        err.contains("/nonexistent/ggml-x.bin") && err.contains("fetch_models.py whisper"),
        "{err}"
    );
}

#[test]
fn no_microphone_is_stated_plainly_and_typed_input_still_works() {
    // An ALSA with no configuration has no devices: what a car computer
    // without a sound card sees.
    let dir = tempfile::tempdir().unwrap();
    let conf = dir.path().join("asound.conf");
    std::fs::write(&conf, "").unwrap();
    let out = drivetune("speech")
        .args(["transcribe", "--mic", "--seconds", "1"])
        .env("ALSA_CONFIG_PATH", &conf)
        .output()
        .unwrap();
    let err = error_of(&out);
    assert!(
        err.contains("no microphone") && err.contains("type the instruction"),
        "{err}"
    );
    assert!(
        !err.contains("ALSA lib"),
        "ALSA's own noise reached the terminal: {err}"
    );
    let help = drivetune("speech")
        .arg("--help")
        .env("ALSA_CONFIG_PATH", &conf)
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(
        help.contains("no microphone found") && help.contains("Typed instructions always work"),
        "{help}"
    );
    let v = json_output(drivetune("speech").args(["ask", "slow down please", "--json"]));
    assert_eq!(v["style"], "conservative");
}

#[test]
fn jfk_in_every_common_wav_layout_transcribes_within_10_percent_word_error_rate() {
    let _cores = take_the_cores();
    let (Some(_model), Some(jfk)) = (
        fetched_model("ggml-tiny.en.bin", "whisper"),
        fetched_model("jfk.wav", "jfk"),
    ) else {
        return;
    };
    let v = json_output(
        drivetune("speech")
            .arg("transcribe")
            .arg(&jfk)
            .arg("--json"),
    );
    let text = v["text"].as_str().unwrap();
    assert!(word_error_rate(JFK, text) <= 0.10, "{text}");
    assert!(v["segments"].as_array().is_some_and(|s| !s.is_empty()));
    assert!(v["segments"][0]["confidence"].as_f64().unwrap() > 0.5);
    assert!(v["elapsed_ms"].as_f64().unwrap() > 0.0);

    let mono = jfk_samples(&jfk);
    let dir = tempfile::tempdir().unwrap();
    // 44.1 kHz stereo through a real resampler (linear interpolation here
    // only to make the test file; the program resamples it back).
    let stereo_44k: Vec<f32> = (0..mono.len() * 441 / 160)
        .flat_map(|i| {
            let t = i as f64 * 160.0 / 441.0;
            let (k, f) = (t as usize, (t - t.floor()) as f32);
            let s = mono[k] * (1.0 - f) + mono.get(k + 1).copied().unwrap_or(0.0) * f;
            [s, s]
        })
        .collect();
    // An 8-bit recording is made at full level (jfk.wav peaks well below it,
    // and 8 bits of a quiet signal is ~6 bits of speech).
    let peak = mono.iter().fold(0.0_f32, |m, s| m.max(s.abs()));
    let loud: Vec<f32> = mono.iter().map(|s| s * 0.98 / peak).collect();
    let layouts = [
        ("u8.wav", spec(16_000, 1, 8, false), loud),
        ("s24.wav", spec(16_000, 1, 24, false), mono.clone()),
        ("f32.wav", spec(16_000, 1, 32, true), mono.clone()),
        ("stereo_44k1.wav", spec(44_100, 2, 16, false), stereo_44k),
    ];
    for (name, s, samples) in layouts {
        let path = dir.path().join(name);
        write_wav(&path, s, &samples);
        let v = json_output(
            drivetune("speech")
                .arg("transcribe")
                .arg(&path)
                .arg("--json"),
        );
        let text = v["text"].as_str().unwrap();
        let e = word_error_rate(JFK, text);
        eprintln!("{name}: WER {e:.3} {text:?}");
        assert!(e <= 0.10, "{name}: WER {e} {text:?}");
    }

    // A header that promises twice the data: what is there is used, and said.
    let bytes = std::fs::read(&jfk).unwrap();
    let at = bytes.windows(4).position(|w| w == b"data").unwrap() + 4;
    let mut lying = bytes.clone();
    let real = u32::from_le_bytes(lying[at..at + 4].try_into().unwrap());
    lying[at..at + 4].copy_from_slice(&(real * 2).to_le_bytes());
    let path = dir.path().join("lying.wav");
    std::fs::write(&path, &lying).unwrap();
    let v = json_output(
        drivetune("speech")
            .arg("transcribe")
            .arg(&path)
            .arg("--json"),
    );
    assert_eq!(v["source"]["truncated"], true);
    assert!(word_error_rate(JFK, v["text"].as_str().unwrap()) <= 0.10);
}

#[test]
fn white_noise_is_a_result_with_low_confidence_not_a_crash() {
    let _cores = take_the_cores();
    let Some(_model) = fetched_model("ggml-tiny.en.bin", "whisper") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let noise: Vec<f32> = (0..16_000 * 3)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 40) as f32 / (1u64 << 24) as f32 * 0.6 - 0.3
        })
        .collect();
    let path = dir.path().join("noise.wav");
    write_wav(&path, spec(16_000, 1, 16, false), &noise);
    let out = transcribe("speech", &path);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!(
        "white noise -> {:?} confidence {}",
        v["text"], v["confidence"]
    );
    let text = v["text"].as_str().unwrap();
    assert!(
        text.is_empty() || v["confidence"].as_f64().unwrap() < 0.6,
        "{v}"
    );
}

fn espeak() -> Option<PathBuf> {
    let found = Command::new("espeak-ng")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        skip_when_missing("espeak-ng is not installed (apt-get install espeak-ng)");
        return None;
    }
    Some(PathBuf::from("espeak-ng"))
}

/// `text` said by espeak-ng in `voice` at `speed` words a minute into
/// `wav`, and what `drivetune transcribe` hears in it.
fn speak_and_transcribe(espeak: &Path, wav: &Path, voice: &str, speed: u32, text: &str) -> String {
    let status = Command::new(espeak)
        .args(["-v", voice, "-s", &speed.to_string(), "-g", "2", "-w"])
        .arg(wav)
        .arg(text)
        .status()
        .unwrap();
    assert!(status.success(), "espeak-ng failed on {text:?}");
    let v = json_output(drivetune("speech").arg("transcribe").arg(wav).arg("--json"));
    v["text"].as_str().unwrap().to_string()
}

fn ask_style(text: &str) -> String {
    let v = json_output(drivetune("speech").args(["ask", text, "--json"]));
    v["style"].as_str().unwrap_or_default().to_string()
}

#[test]
fn spoken_commands_keep_their_key_words_and_their_style() {
    let _cores = take_the_cores();
    let (Some(_model), Some(espeak)) = (fetched_model("ggml-tiny.en.bin", "whisper"), espeak())
    else {
        return;
    };
    let lines: Vec<(String, Vec<String>)> = include_str!("data/spoken_instructions.txt")
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (text, keys) = l.split_once('|').unwrap();
            (
                text.trim().to_string(),
                keys.split_whitespace().map(str::to_string).collect(),
            )
        })
        .collect();
    assert!(lines.len() >= 20);
    let voices = [
        "en-us",
        "en-gb",
        "en-us+f3",
        "en-gb-x-rp",
        "en-us+f2",
        "en-gb+f4",
    ];
    let speeds = [135, 150, 165, 145];
    let dir = tempfile::tempdir().unwrap();
    let (mut keys, mut heard, mut same_style) = (0, 0, 0);
    for (i, (text, key_words)) in lines.iter().enumerate() {
        let wav = dir.path().join(format!("{i}.wav"));
        let (voice, speed) = (voices[i % voices.len()], speeds[i % speeds.len()]);
        let transcript = speak_and_transcribe(&espeak, &wav, voice, speed, text);
        let got = normalised_words(&transcript);
        let hits = key_words
            .iter()
            .filter(|k| got.iter().any(|w| stem(w) == stem(k)))
            .count();
        keys += key_words.len();
        heard += hits;
        let (typed, spoken) = (ask_style(text), ask_style(&transcript));
        same_style += usize::from(typed == spoken);
        eprintln!(
            "{voice:10} {speed} {text:?} -> {transcript:?} keys {hits}/{} style {typed}/{spoken}",
            key_words.len()
        );
    }
    let key_rate = heard as f64 / keys as f64;
    let style_rate = same_style as f64 / lines.len() as f64;
    eprintln!(
        "key words heard {heard}/{keys} ({:.1} %), same style {same_style}/{} ({:.1} %)",
        100.0 * key_rate,
        lines.len(),
        100.0 * style_rate
    );
    assert!(key_rate >= 0.90, "key words {key_rate}");
    assert!(style_rate >= 0.90, "style {style_rate}");
}

/// A rating said aloud in the post-trip dialog (push-to-talk, as for a
/// request): espeak-ng's voices through whisper, then the dialog's reading
/// of the stars.
#[test]
fn spoken_ratings_come_through_whisper_with_their_stars() {
    let _cores = take_the_cores();
    let (Some(_model), Some(espeak)) = (fetched_model("ggml-tiny.en.bin", "whisper"), espeak())
    else {
        return;
    };
    let said = [
        ("Four stars, the turn was smooth.", Some(4)),
        ("I'd give it a two, the brakes were harsh.", Some(2)),
        ("Three out of five.", Some(3)),
        ("It was lovely, five.", Some(5)),
        ("One star, far too fast.", Some(1)),
        ("The ride was fine.", None),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut right = 0;
    for (i, (text, stars)) in said.iter().enumerate() {
        let wav = dir.path().join(format!("r{i}.wav"));
        let voice = ["en-us", "en-gb", "en-us+f3"][i % 3];
        let transcript = speak_and_transcribe(&espeak, &wav, voice, 150, text);
        let got = drivetune::tui::spoken_stars(&transcript);
        eprintln!("{voice:8} {text:?} -> {transcript:?} -> {got:?}");
        right += usize::from(got == *stars);
    }
    // Whisper may mishear one (a number word is short); never more.
    assert!(
        right + 1 >= said.len(),
        "{right} of {} read right",
        said.len()
    );
}

#[test]
fn whisper_transcribes_correctly_while_a_llama_model_is_loaded_in_this_process() {
    use drivetune::llm::{LlmConfig, LlmPolicy};
    use drivetune::policy::{Envelope, PolicyInput, Ranges, decide, system_message};
    use drivetune::scene::SceneDescription;
    use drivetune::sim::Weather;
    let _cores = take_the_cores();
    let (Some(_w), Some(jfk), Some(_l)) = (
        fetched_model("ggml-tiny.en.bin", "whisper"),
        fetched_model("jfk.wav", "jfk"),
        fetched_model("SmolLM2-135M-Instruct.Q4_1.gguf", "smollm2"),
    ) else {
        return;
    };
    // llama.cpp's ggml is in this process (a model loaded and deciding);
    // whisper.cpp runs in its own process with its own ggml, as in the screen.
    let mut config = LlmConfig::shipped().unwrap();
    config.fallback_to_builtin = false;
    config.budget_ms = 60_000;
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(&config.model);
    let llm = LlmPolicy::open(&path, config, Ranges::shipped().unwrap()).expect("SmolLM2 loads");
    let env = Envelope::shipped().unwrap();
    let scene = SceneDescription::from_weather(Weather::Sunny);
    let system = system_message(
        env.ranges(),
        "demo",
        Some(ScenarioKind::LeftTurn),
        &scene.text,
    );
    let ask = |text: &str| {
        decide(
            &llm,
            &env,
            &env.ranges().default_matrix(),
            &PolicyInput {
                instruction: text,
                system_message: &system,
                frame: None,
                scene_hint: Some(scene.clone()),
                history: &[],
                scenario: Some(ScenarioKind::LeftTurn),
            },
        )
        .expect("the language model decides")
    };
    ask("take the turn gently");
    let speech = drivetune_speech::SpeechConfig::shipped().unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(&speech.model);
    let mut whisper = drivetune_speech::WhisperProcess::spawn(&speech, Some(&model), None).unwrap();
    let audio = drivetune_speech::load_wav(&jfk, &speech).unwrap();
    let t = whisper.transcribe(&audio.audio).unwrap();
    assert!(word_error_rate(JFK, &t.text) <= 0.10, "{:?}", t.text);
    // And the language model still answers after it.
    ask(&t.text);
}

/// Real recordings, not synthetic speech: Debian's `pocketsphinx-testdata`
/// (16 kHz mono read speech from LibriVox, spoken card names, and
/// `goforward.raw`, "go forward ten meters") through `drivetune transcribe`,
/// scored by word error rate against their transcripts.
#[test]
fn real_recordings_transcribe_within_their_word_error_rate() {
    let _cores = take_the_cores();
    let data = Path::new("/usr/share/pocketsphinx/test/data");
    let Some(_model) = fetched_model("ggml-tiny.en.bin", "whisper") else {
        return;
    };
    if !data.is_dir() {
        skip_when_missing(
            "pocketsphinx-testdata is not installed (apt-get install pocketsphinx-testdata)",
        );
        return;
    }
    // "(id)" at the end of each transcript line names its WAV.
    let read_transcripts = |file: &Path, dir: &Path| -> Vec<(PathBuf, String)> {
        std::fs::read_to_string(file)
            .unwrap()
            .lines()
            .filter_map(|l| {
                let (text, id) = l.rsplit_once('(')?;
                let id = id.trim().trim_end_matches(')');
                let text = text.replace("<s>", "").replace("</s>", "");
                Some((dir.join(format!("{id}.wav")), text.trim().to_string()))
            })
            .filter(|(p, _)| p.is_file())
            .collect()
    };
    let mut items = read_transcripts(&data.join("librivox/transcription"), &data.join("librivox"));
    let cards = read_transcripts(&data.join("cards/cards.transcription"), &data.join("cards"));
    items.extend(cards.into_iter().take(5));
    // goforward.raw: raw s16le 16 kHz mono, wrapped in a WAV here.
    let dir = tempfile::tempdir().unwrap();
    let raw = std::fs::read(data.join("goforward.raw")).unwrap();
    let samples: Vec<f32> = raw
        .chunks_exact(2)
        .map(|b| f32::from(i16::from_le_bytes([b[0], b[1]])) / 32_768.0)
        .collect();
    let goforward = dir.path().join("goforward.wav");
    write_wav(&goforward, spec(16_000, 1, 16, false), &samples);
    items.push((goforward, "go forward ten meters".to_string()));
    assert!(items.len() >= 8, "only {} recordings found", items.len());
    // Scored as Whisper's own English normaliser does: numbers as digits on
    // both sides ("ten" = "10"), hyphens as spaces, "Mr." as "mister".
    let standard = |text: &str| -> String {
        const NUMBERS: [&str; 11] = [
            "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
        ];
        normalised_words(&text.replace('-', " "))
            .into_iter()
            .map(|w| match NUMBERS.iter().position(|n| *n == w) {
                Some(i) => i.to_string(),
                None if w == "mr" => "mister".to_string(),
                None => w,
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    let (mut errors, mut words) = (0.0, 0usize);
    for (wav, expected) in &items {
        let v = json_output(drivetune("speech").arg("transcribe").arg(wav).arg("--json"));
        let got = v["text"].as_str().unwrap().to_string();
        let n = normalised_words(expected).len();
        let wer = word_error_rate(&standard(expected), &standard(&got));
        errors += wer * n as f64;
        words += n;
        eprintln!("{:>5.1} % {expected:?} -> {got:?}", 100.0 * wer);
    }
    let wer = errors / words as f64;
    eprintln!(
        "word error rate over {} recordings ({words} words): {:.1} %",
        items.len(),
        100.0 * wer
    );
    // Measured 7.3 % here (96 words; "ill disposed" heard as "old-sposed",
    // "clubs" as "cloves"); the floor leaves room for another CPU, not for a
    // broken conversion or resampler.
    assert!(wer <= 0.12, "word error rate {wer}");
}
