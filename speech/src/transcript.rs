//! What a transcription gives back, and the preparation every transcription
//! shares (16 kHz, silence cut, length checks), wherever whisper runs.

use serde::{Deserialize, Serialize};

use super::audio::{Audio, level_dbfs, loud_span, resample, trim_silence};
use super::{SpeechConfig, SpeechError};

/// One stretch of the transcript.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Segment {
    pub text: String,
    pub start_s: f64,
    pub end_s: f64,
    /// Mean probability of the segment's text tokens (0-1).
    pub confidence: f32,
    pub no_speech_probability: f32,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Transcript {
    /// The words, non-speech annotations ("[BLANK_AUDIO]", "(wind)") removed.
    pub text: String,
    pub segments: Vec<Segment>,
    /// Mean segment confidence, weighted by text length; 0 when nothing was heard.
    pub confidence: f32,
    pub language: String,
    pub audio_s: f64,
    /// After leading and trailing silence were cut.
    pub speech_s: f64,
    /// Whisper's own work (inside the speech process).
    pub transcribe_ms: f64,
    /// Everything: preparation, the round trip to the process, whisper.
    pub elapsed_ms: f64,
    /// elapsed / audio; below 1 is faster than real time.
    pub real_time_factor: f64,
}

impl Transcript {
    /// Joins the kept segments into the transcript of `prepared`.
    pub fn assemble(
        segments: Vec<Segment>,
        prepared: &Prepared,
        language: &str,
        transcribe_ms: f64,
        elapsed_ms: f64,
    ) -> Transcript {
        let text = segments
            .iter()
            .map(|s| s.text.as_str())
            .collect::<Vec<_>>()
            .join(" ");
        let weight: f64 = segments.iter().map(|s| s.text.len() as f64).sum();
        let confidence = if weight > 0.0 {
            (segments
                .iter()
                .map(|s| f64::from(s.confidence) * s.text.len() as f64)
                .sum::<f64>()
                / weight) as f32
        } else {
            0.0
        };
        Transcript {
            text,
            segments,
            confidence,
            language: language.to_string(),
            audio_s: prepared.audio_s,
            speech_s: prepared.speech_s,
            transcribe_ms,
            elapsed_ms,
            real_time_factor: elapsed_ms / 1000.0 / prepared.audio_s.max(1e-9),
        }
    }
}

/// Audio ready for whisper: 16 kHz mono, silence cut, at least 1.1 s long.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub samples: Vec<f32>,
    pub audio_s: f64,
    pub speech_s: f64,
}

/// Resamples, checks the length, cuts silence; refuses audio with nothing to
/// hear in it before any model time is spent.
pub fn prepare(audio: &Audio, config: &SpeechConfig) -> Result<Prepared, SpeechError> {
    let audio = resample(&audio.samples, audio.rate_hz, config.sample_rate_hz)?;
    let audio_s = audio.seconds();
    if audio_s > config.max_file_s {
        return Err(SpeechError::TooLong {
            seconds: audio_s,
            limit_s: config.max_file_s,
        });
    }
    let Some((start, end)) = loud_span(&audio, config) else {
        let frame = (audio.rate_hz as usize / 50).max(1);
        let peak_dbfs = audio
            .samples
            .chunks(frame)
            .map(level_dbfs)
            .fold(-100.0_f32, f32::max);
        return Err(SpeechError::NoSpeech { peak_dbfs });
    };
    let speech_s = (end - start) as f64 / f64::from(audio.rate_hz);
    if speech_s < config.min_speech_s {
        return Err(SpeechError::TooShort {
            seconds: speech_s,
            min_s: config.min_speech_s,
        });
    }
    // whisper.cpp skips input under 1 s ("input is too short"); pad a short
    // word with silence instead.
    let mut samples = trim_silence(&audio, config).samples;
    let padded = config.sample_rate_hz as usize * 11 / 10;
    if samples.len() < padded {
        samples.resize(padded, 0.0);
    }
    Ok(Prepared {
        samples,
        audio_s,
        speech_s,
    })
}

/// Drops whisper's non-speech annotations — "[BLANK_AUDIO]", "(engine
/// revving)", "*sigh*", "♪" — and tidies the spaces.
pub fn keep_spoken_words(raw: &str) -> String {
    let mut out = String::with_capacity(raw.len());
    let mut closing: Option<char> = None;
    for c in raw.chars() {
        match closing {
            Some(end) if c == end => closing = None,
            Some(_) => {}
            None => match c {
                '[' => closing = Some(']'),
                '(' => closing = Some(')'),
                '*' => closing = Some('*'),
                '♪' | '♫' => {}
                _ => out.push(c),
            },
        }
    }
    out.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Lower-case words without punctuation: how transcripts are compared.
pub fn normalised_words(s: &str) -> Vec<String> {
    s.split_whitespace()
        .map(|w| {
            w.chars()
                .filter(|c| c.is_alphanumeric())
                .collect::<String>()
                .to_lowercase()
        })
        .filter(|w| !w.is_empty())
        .collect()
}

/// Word error rate: the word-level edit distance from `reference` to
/// `hypothesis` over the reference's length (case and punctuation ignored).
pub fn word_error_rate(reference: &str, hypothesis: &str) -> f64 {
    let (r, h) = (normalised_words(reference), normalised_words(hypothesis));
    let mut row: Vec<usize> = (0..=h.len()).collect();
    for i in 1..=r.len() {
        let mut previous = row[0];
        row[0] = i;
        for j in 1..=h.len() {
            let substitution = previous + usize::from(r[i - 1] != h[j - 1]);
            previous = row[j];
            row[j] = substitution.min(row[j] + 1).min(row[j - 1] + 1);
        }
    }
    row[h.len()] as f64 / r.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    #[test]
    fn word_error_rate_counts_edits_and_ignores_case_and_punctuation() {
        assert_eq!(word_error_rate("ask not what", "Ask not, what!"), 0.0);
        assert!((word_error_rate("a b c d", "a x c") - 0.5).abs() < 1e-9);
        assert_eq!(word_error_rate("a b", ""), 1.0);
    }

    use super::*;

    fn config() -> SpeechConfig {
        SpeechConfig::shipped().unwrap()
    }

    #[test]
    fn annotations_are_removed_and_words_kept() {
        assert_eq!(keep_spoken_words(" [BLANK_AUDIO]"), "");
        assert_eq!(
            keep_spoken_words(" (wind blowing) Slow down."),
            "Slow down."
        );
        assert_eq!(
            keep_spoken_words(" ♪ go faster *sigh* please"),
            "go faster please"
        );
        assert_eq!(
            keep_spoken_words("Take the turn slowly"),
            "Take the turn slowly"
        );
    }

    #[test]
    fn silence_is_no_speech_and_a_click_is_too_short() {
        let silence = Audio {
            samples: vec![0.0; 32_000],
            rate_hz: 16_000,
        };
        assert!(matches!(
            prepare(&silence, &config()),
            Err(SpeechError::NoSpeech { .. })
        ));
        let mut click = vec![0.0; 32_000];
        for s in &mut click[16_000..16_160] {
            *s = 0.5;
        }
        let click = Audio {
            samples: click,
            rate_hz: 16_000,
        };
        match prepare(&click, &config()) {
            Err(SpeechError::TooShort { seconds, .. }) => assert!(seconds < 0.25, "{seconds}"),
            other => panic!("expected too short, got {:?}", other.map(|p| p.speech_s)),
        }
    }

    #[test]
    fn short_speech_is_padded_to_what_whisper_reads_and_long_audio_refused() {
        let c = config();
        let tone: Vec<f32> = (0..8_000).map(|i| 0.3 * (i as f32 * 0.1).sin()).collect();
        let p = prepare(
            &Audio {
                samples: tone,
                rate_hz: 16_000,
            },
            &c,
        )
        .unwrap();
        assert_eq!(p.samples.len(), 17_600);
        assert!((p.speech_s - 0.5).abs() < 0.021, "{}", p.speech_s);
        assert!((p.audio_s - 0.5).abs() < 1e-9);
        let long = Audio {
            samples: vec![0.1; 16_000 * 301],
            rate_hz: 16_000,
        };
        assert!(matches!(
            prepare(&long, &c),
            Err(SpeechError::TooLong { .. })
        ));
    }
}
