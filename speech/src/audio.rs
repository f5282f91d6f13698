//! Audio into the form whisper reads: mono, 16 kHz, f32 in [-1, 1], silence
//! trimmed. WAV files of any common layout, and the microphone's native
//! stream, both pass through here.

use std::io::Read;
use std::path::Path;

use rubato::audioadapter_buffers::owned::InterleavedOwned;
use rubato::{Fft, FixedSync, Resampler};

use super::{SpeechConfig, SpeechError};

/// Mono audio at a known rate.
#[derive(Debug, Clone, PartialEq)]
pub struct Audio {
    pub samples: Vec<f32>,
    pub rate_hz: u32,
}

impl Audio {
    pub fn seconds(&self) -> f64 {
        if self.rate_hz == 0 {
            return 0.0;
        }
        self.samples.len() as f64 / f64::from(self.rate_hz)
    }
}

/// What a WAV file held, before and after conversion.
#[derive(Debug, Clone)]
pub struct WavAudio {
    /// Mono, 16 kHz.
    pub audio: Audio,
    pub source_rate_hz: u32,
    pub source_channels: u16,
    /// "16-bit int", "32-bit float" …
    pub source_format: String,
    /// The header promised more samples than the file holds (a recording cut
    /// short, or a streaming header); what was there is used.
    pub truncated: bool,
}

/// Reads a WAV file (8/16/24/32-bit integer or 32-bit float PCM, any rate,
/// any channel count) into 16 kHz mono.
pub fn load_wav(path: &Path, config: &SpeechConfig) -> Result<WavAudio, SpeechError> {
    let shown = path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| SpeechError::Wav {
        path: shown.clone(),
        why: e.to_string(),
    })?;
    decode_wav(std::io::BufReader::new(file), &shown, config)
}

/// [`load_wav`] over any reader; `name` is how errors refer to it.
pub fn decode_wav<R: Read>(
    reader: R,
    name: &str,
    config: &SpeechConfig,
) -> Result<WavAudio, SpeechError> {
    let wav_error = |why: String| SpeechError::Wav {
        path: name.to_string(),
        why,
    };
    let mut reader = hound::WavReader::new(reader).map_err(|e| wav_error(e.to_string()))?;
    let spec = reader.spec();
    if spec.channels == 0 || spec.sample_rate == 0 {
        return Err(wav_error(format!(
            "header says {} channels at {} Hz",
            spec.channels, spec.sample_rate
        )));
    }
    // The header's length may lie (either way), so the decoded samples decide,
    // and decoding stops at the limit rather than holding an hour in memory.
    let limit = (config.max_file_s * f64::from(spec.sample_rate)) as usize * spec.channels as usize;

    let mut truncated = false;
    let mut interleaved = Vec::with_capacity((reader.len() as usize).min(limit));
    match spec.sample_format {
        hound::SampleFormat::Float => {
            if spec.bits_per_sample != 32 {
                return Err(wav_error(format!(
                    "{}-bit float samples (only 32-bit float is read)",
                    spec.bits_per_sample
                )));
            }
            for sample in reader.samples::<f32>() {
                match sample {
                    Ok(s) => interleaved.push(if s.is_finite() {
                        s.clamp(-1.0, 1.0)
                    } else {
                        0.0
                    }),
                    Err(_) => {
                        truncated = true;
                        break;
                    }
                }
                if interleaved.len() > limit {
                    break;
                }
            }
        }
        hound::SampleFormat::Int => {
            if !(8..=32).contains(&spec.bits_per_sample) {
                return Err(wav_error(format!(
                    "{}-bit integer samples",
                    spec.bits_per_sample
                )));
            }
            let full_scale = (1u64 << (spec.bits_per_sample - 1)) as f32;
            for sample in reader.samples::<i32>() {
                match sample {
                    Ok(s) => interleaved.push(s as f32 / full_scale),
                    Err(_) => {
                        truncated = true;
                        break;
                    }
                }
                if interleaved.len() > limit {
                    break;
                }
            }
        }
    }
    if interleaved.len() > limit {
        return Err(SpeechError::TooLong {
            seconds: interleaved.len() as f64 / spec.channels as f64 / f64::from(spec.sample_rate),
            limit_s: config.max_file_s,
        });
    }
    // Whole frames only: a file cut mid-frame loses the partial frame.
    interleaved.truncate(interleaved.len() - interleaved.len() % spec.channels as usize);
    if interleaved.is_empty() {
        return Err(SpeechError::Empty {
            path: name.to_string(),
        });
    }
    let mono = downmix(&interleaved, spec.channels);
    let audio = resample(&mono, spec.sample_rate, config.sample_rate_hz)?;
    let kind = match spec.sample_format {
        hound::SampleFormat::Float => "float",
        hound::SampleFormat::Int => "int",
    };
    Ok(WavAudio {
        audio,
        source_rate_hz: spec.sample_rate,
        source_channels: spec.channels,
        source_format: format!("{}-bit {kind}", spec.bits_per_sample),
        truncated,
    })
}

/// Interleaved frames -> mono by averaging the channels (keeps a signal
/// present equally in all channels at its amplitude).
pub fn downmix(interleaved: &[f32], channels: u16) -> Vec<f32> {
    let channels = usize::from(channels.max(1));
    if channels == 1 {
        return interleaved.to_vec();
    }
    interleaved
        .chunks_exact(channels)
        .map(|frame| frame.iter().sum::<f32>() / channels as f32)
        .collect()
}

/// Band-limited resampling (rubato's FFT resampler, which filters above the
/// lower Nyquist frequency before changing the rate), with its start-up delay
/// removed so the output lines up with the input.
pub fn resample(mono: &[f32], from_hz: u32, to_hz: u32) -> Result<Audio, SpeechError> {
    if from_hz == to_hz || mono.is_empty() {
        return Ok(Audio {
            samples: mono.to_vec(),
            rate_hz: to_hz,
        });
    }
    let fail = |why: String| SpeechError::Resample {
        from_hz,
        to_hz,
        why,
    };
    let mut resampler =
        Fft::<f32>::new(from_hz as usize, to_hz as usize, 1024, 1, FixedSync::Input)
            .map_err(|e| fail(e.to_string()))?;
    let input = InterleavedOwned::new_from(mono.to_vec(), 1, mono.len())
        .map_err(|e| fail(e.to_string()))?;
    let output = resampler
        .process_all(&input, mono.len(), None)
        .map_err(|e| fail(e.to_string()))?;
    Ok(Audio {
        samples: output.take_data(),
        rate_hz: to_hz,
    })
}

/// RMS level in dBFS (a full-scale sine is -3 dBFS); -100 for silence. The
/// screen's level meter.
pub fn level_dbfs(samples: &[f32]) -> f32 {
    if samples.is_empty() {
        return -100.0;
    }
    let mean_square = samples.iter().map(|s| s * s).sum::<f32>() / samples.len() as f32;
    (10.0 * mean_square.max(1e-10).log10()).max(-100.0)
}

/// The samples from the first to the last loud frame (see
/// `assets/speech/speech.toml` for the rule), padding not included; `None`
/// when nothing is loud.
pub fn loud_span(audio: &Audio, config: &SpeechConfig) -> Option<(usize, usize)> {
    let frame = (audio.rate_hz as usize * config.trim_frame_ms as usize / 1000).max(1);
    let levels: Vec<f32> = audio.samples.chunks(frame).map(level_dbfs).collect();
    let peak = levels.iter().copied().fold(-100.0_f32, f32::max);
    let threshold = config.trim_floor_dbfs.max(peak - config.trim_below_peak_db);
    let loud = |l: &f32| *l >= threshold;
    let first = levels.iter().position(loud)?;
    let last = levels.iter().rposition(loud)?;
    Some((first * frame, ((last + 1) * frame).min(audio.samples.len())))
}

/// Cuts leading and trailing silence, keeping `trim_pad_ms` on each side;
/// all-silent audio comes back empty.
pub fn trim_silence(audio: &Audio, config: &SpeechConfig) -> Audio {
    let Some((start, end)) = loud_span(audio, config) else {
        return Audio {
            samples: Vec::new(),
            rate_hz: audio.rate_hz,
        };
    };
    let pad = audio.rate_hz as usize * config.trim_pad_ms as usize / 1000;
    let start = start.saturating_sub(pad);
    let end = (end + pad).min(audio.samples.len());
    Audio {
        samples: audio.samples[start..end].to_vec(),
        rate_hz: audio.rate_hz,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> SpeechConfig {
        SpeechConfig::shipped().expect("shipped speech config")
    }

    fn tone(freq: f32, rate: u32, seconds: f32, amplitude: f32) -> Vec<f32> {
        let n = (rate as f32 * seconds) as usize;
        (0..n)
            .map(|i| amplitude * (2.0 * std::f32::consts::PI * freq * i as f32 / rate as f32).sin())
            .collect()
    }

    /// Frequency from zero crossings over the middle of the signal, where the
    /// resampler's edges play no part.
    fn frequency(samples: &[f32], rate: u32) -> f32 {
        let middle = &samples[samples.len() / 4..samples.len() * 3 / 4];
        let crossings = middle
            .windows(2)
            .filter(|w| w[0] < 0.0 && w[1] >= 0.0)
            .count();
        crossings as f32 * rate as f32 / middle.len() as f32
    }

    fn peak(samples: &[f32]) -> f32 {
        let middle = &samples[samples.len() / 4..samples.len() * 3 / 4];
        middle.iter().fold(0.0_f32, |m, s| m.max(s.abs()))
    }

    #[test]
    fn a_1khz_tone_at_44k1_stereo_keeps_frequency_and_amplitude_at_16k_mono() {
        let left = tone(1000.0, 44_100, 1.0, 0.5);
        let interleaved: Vec<f32> = left.iter().flat_map(|s| [*s, *s]).collect();
        let mono = downmix(&interleaved, 2);
        let out = resample(&mono, 44_100, 16_000).unwrap();
        assert_eq!(out.rate_hz, 16_000);
        let expected_len = 16_000.0;
        assert!(
            (out.samples.len() as f32 - expected_len).abs() <= 16.0,
            "{}",
            out.samples.len()
        );
        let f = frequency(&out.samples, 16_000);
        assert!((f - 1000.0).abs() < 5.0, "frequency {f}");
        let a = peak(&out.samples);
        assert!((a - 0.5).abs() < 0.01, "amplitude {a}");
    }

    #[test]
    fn tones_above_the_new_nyquist_are_filtered_not_folded_back() {
        // A 10 kHz tone cannot exist at 16 kHz (Nyquist 8 kHz); dropping samples
        // would alias it to 6 kHz at full strength.
        let high = tone(10_000.0, 48_000, 1.0, 0.5);
        let out = resample(&high, 48_000, 16_000).unwrap();
        assert!(
            peak(&out.samples) < 0.01,
            "alias left at {}",
            peak(&out.samples)
        );
    }

    #[test]
    fn downmix_averages_channels() {
        assert_eq!(downmix(&[1.0, 0.0, 0.5, 0.5], 2), vec![0.5, 0.5]);
        let three = downmix(&[0.3, 0.6, 0.9], 3);
        assert_eq!(three.len(), 1);
        assert!((three[0] - 0.6).abs() < 1e-6, "{three:?}");
    }

    #[test]
    fn silence_is_trimmed_from_both_ends_with_padding() {
        let c = config();
        let mut samples = vec![0.0; 16_000];
        samples.extend(tone(300.0, 16_000, 0.5, 0.3));
        samples.extend(vec![0.0; 16_000]);
        let trimmed = trim_silence(
            &Audio {
                samples,
                rate_hz: 16_000,
            },
            &c,
        );
        let expected = 0.5 + 2.0 * f64::from(c.trim_pad_ms) / 1000.0;
        assert!(
            (trimmed.seconds() - expected).abs() < 0.03,
            "{}",
            trimmed.seconds()
        );
        let silent = Audio {
            samples: vec![0.0; 16_000],
            rate_hz: 16_000,
        };
        assert!(trim_silence(&silent, &c).samples.is_empty());
    }

    #[test]
    fn level_meter_reads_a_full_scale_sine_at_minus_3_dbfs() {
        let l = level_dbfs(&tone(1000.0, 16_000, 0.5, 1.0));
        assert!((l + 3.01).abs() < 0.05, "{l}");
        assert_eq!(level_dbfs(&[]), -100.0);
        assert_eq!(level_dbfs(&[0.0; 100]), -100.0);
    }
}
