//! The microphone: a cpal input stream at the device's native rate and
//! channel count into a bounded buffer, push-to-talk start/stop, a level
//! meter for the screen. Conversion to 16 kHz mono happens on stop.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SampleFormat, SizedSample};

use super::audio::{Audio, downmix, level_dbfs, resample};
use super::{SpeechConfig, SpeechError};

/// Samples from the stream's callback: kept only while push-to-talk is held,
/// at most `capacity` of them (the utterance cap), the level always.
pub struct CaptureBuffer {
    samples: Mutex<VecDeque<f32>>,
    capacity: usize,
    recording: AtomicBool,
    capped: AtomicBool,
    level_bits: AtomicU32,
}

impl CaptureBuffer {
    pub fn new(capacity: usize) -> CaptureBuffer {
        CaptureBuffer {
            samples: Mutex::new(VecDeque::with_capacity(capacity.min(1 << 22))),
            capacity,
            recording: AtomicBool::new(false),
            capped: AtomicBool::new(false),
            level_bits: AtomicU32::new((-100.0_f32).to_bits()),
        }
    }

    /// Called from the audio callback: short, never blocks for long.
    pub fn push(&self, interleaved: &[f32]) {
        self.level_bits
            .store(level_dbfs(interleaved).to_bits(), Ordering::Relaxed);
        if !self.recording.load(Ordering::Relaxed) {
            return;
        }
        let Ok(mut samples) = self.samples.lock() else {
            return;
        };
        let room = self.capacity.saturating_sub(samples.len());
        if room < interleaved.len() {
            self.capped.store(true, Ordering::Relaxed);
        }
        samples.extend(interleaved.iter().take(room));
    }

    pub fn start(&self) {
        if let Ok(mut samples) = self.samples.lock() {
            samples.clear();
        }
        self.capped.store(false, Ordering::Relaxed);
        self.recording.store(true, Ordering::Relaxed);
    }

    /// Stops recording; returns what was held and whether the cap cut it.
    pub fn stop(&self) -> (Vec<f32>, bool) {
        self.recording.store(false, Ordering::Relaxed);
        let held = self
            .samples
            .lock()
            .map(|mut s| s.drain(..).collect())
            .unwrap_or_default();
        (held, self.capped.load(Ordering::Relaxed))
    }

    pub fn is_recording(&self) -> bool {
        self.recording.load(Ordering::Relaxed)
    }

    pub fn held(&self) -> usize {
        self.samples.lock().map(|s| s.len()).unwrap_or(0)
    }

    /// RMS of the latest callback's samples, dBFS.
    pub fn level_dbfs(&self) -> f32 {
        f32::from_bits(self.level_bits.load(Ordering::Relaxed))
    }
}

/// An input device, as listed for `--mic NAME`.
#[derive(Debug, Clone)]
pub struct InputDevice {
    pub name: String,
    pub is_default: bool,
}

/// ALSA prints its complaints (no card, unknown PCM) to stderr, which is the
/// terminal the screen draws on: run `f` with fd 2 pointed at /dev/null.
pub fn quiet_stderr<T>(f: impl FnOnce() -> T) -> T {
    #[cfg(unix)]
    {
        // SAFETY: dup/dup2/open/close on fds we own; fd 2 is restored before return.
        unsafe {
            let saved = libc::dup(2);
            let null = libc::open(c"/dev/null".as_ptr(), libc::O_WRONLY);
            if saved < 0 || null < 0 {
                return f();
            }
            libc::dup2(null, 2);
            libc::close(null);
            let out = f();
            libc::dup2(saved, 2);
            libc::close(saved);
            out
        }
    }
    #[cfg(not(unix))]
    f()
}

/// ALSA's `null` PCM "captures" zeros forever: not a microphone.
fn is_null_device(device: &cpal::Device) -> bool {
    device.id().is_ok_and(|id| id.id() == "null")
}

/// The host's input devices (empty on a machine without a sound card).
pub fn input_devices() -> Vec<InputDevice> {
    quiet_stderr(|| {
        let host = cpal::default_host();
        let default = host
            .default_input_device()
            .and_then(|d| d.description().ok())
            .map(|d| d.name().to_string());
        host.input_devices()
            .map(|devices| {
                devices
                    .filter(|d| !is_null_device(d))
                    .filter_map(|d| d.description().ok())
                    .map(|d| InputDevice {
                        is_default: default.as_deref() == Some(d.name()),
                        name: d.name().to_string(),
                    })
                    .collect()
            })
            .unwrap_or_default()
    })
}

/// An open microphone stream. The stream lives on its own thread (cpal
/// streams are not `Send` on every host); dropping this stops it.
pub struct Microphone {
    buffer: Arc<CaptureBuffer>,
    device: String,
    native_rate_hz: u32,
    channels: u16,
    target_rate_hz: u32,
    stop: Option<mpsc::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Microphone {
    /// Opens the default input device, or the one whose name contains `name`.
    pub fn open(name: Option<&str>, config: &SpeechConfig) -> Result<Microphone, SpeechError> {
        let (ready_tx, ready_rx) = mpsc::channel();
        let (stop_tx, stop_rx) = mpsc::channel::<()>();
        let wanted = name.map(str::to_string);
        let max_s = config.max_utterance_s;
        let thread = std::thread::Builder::new()
            .name("microphone".into())
            .spawn(move || {
                let opened = quiet_stderr(|| open_stream(wanted.as_deref(), max_s));
                match opened {
                    Ok((stream, info)) => {
                        let _ = ready_tx.send(Ok(info));
                        // Hold the stream until the Microphone is dropped.
                        let _ = stop_rx.recv();
                        drop(stream);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| SpeechError::Microphone {
                device: name.unwrap_or("default").into(),
                why: e.to_string(),
            })?;
        let info = ready_rx
            .recv_timeout(Duration::from_secs(5))
            .map_err(|_| SpeechError::Microphone {
                device: name.unwrap_or("default").into(),
                why: "the audio system did not answer within 5 s".into(),
            })??;
        Ok(Microphone {
            buffer: info.buffer,
            device: info.device,
            native_rate_hz: info.rate_hz,
            channels: info.channels,
            target_rate_hz: config.sample_rate_hz,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }

    pub fn device_name(&self) -> &str {
        &self.device
    }

    /// "48000 Hz, 2 ch": what the device delivers before conversion.
    pub fn native_format(&self) -> String {
        format!("{} Hz, {} ch", self.native_rate_hz, self.channels)
    }

    /// Push-to-talk pressed.
    pub fn start(&self) {
        self.buffer.start();
    }

    /// Push-to-talk released: the utterance as 16 kHz mono, and whether it
    /// hit the length cap.
    pub fn stop(&self) -> Result<(Audio, bool), SpeechError> {
        let (interleaved, capped) = self.buffer.stop();
        let mono = downmix(&interleaved, self.channels);
        Ok((
            resample(&mono, self.native_rate_hz, self.target_rate_hz)?,
            capped,
        ))
    }

    pub fn is_recording(&self) -> bool {
        self.buffer.is_recording()
    }

    /// Seconds held so far in this utterance.
    pub fn recorded_s(&self) -> f64 {
        self.buffer.held() as f64 / f64::from(self.native_rate_hz) / f64::from(self.channels.max(1))
    }

    pub fn level_dbfs(&self) -> f32 {
        self.buffer.level_dbfs()
    }
}

impl Drop for Microphone {
    fn drop(&mut self) {
        self.stop.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

struct StreamInfo {
    buffer: Arc<CaptureBuffer>,
    device: String,
    rate_hz: u32,
    channels: u16,
}

fn open_stream(name: Option<&str>, max_s: f64) -> Result<(cpal::Stream, StreamInfo), SpeechError> {
    let host = cpal::default_host();
    let device = match name {
        None => host
            .default_input_device()
            .ok_or_else(|| SpeechError::NoMicrophone {
                why: "no default input device".into(),
            })?,
        Some(wanted) => host
            .input_devices()
            .map_err(|e| SpeechError::NoMicrophone { why: e.to_string() })?
            .filter(|d| !is_null_device(d))
            .find(|d| d.description().is_ok_and(|x| x.name().contains(wanted)))
            .ok_or_else(|| SpeechError::NoMicrophone {
                why: format!("no input device named {wanted:?}"),
            })?,
    };
    if is_null_device(&device) {
        return Err(SpeechError::NoMicrophone {
            why: "only ALSA's null device".into(),
        });
    }
    let device_name = device
        .description()
        .map(|d| d.name().to_string())
        .unwrap_or_else(|_| "input".into());
    let mic_error = |why: String| SpeechError::Microphone {
        device: device_name.clone(),
        why,
    };
    let supported = device
        .default_input_config()
        .map_err(|e| SpeechError::NoMicrophone {
            why: format!("{device_name}: {e}"),
        })?;
    let rate_hz = supported.sample_rate();
    let channels = supported.channels();
    let capacity = (max_s * f64::from(rate_hz)) as usize * usize::from(channels);
    let buffer = Arc::new(CaptureBuffer::new(capacity));
    let format = supported.sample_format();
    let config: cpal::StreamConfig = supported.into();
    let stream = match format {
        SampleFormat::F32 => build::<f32>(&device, config, &buffer),
        SampleFormat::I16 => build::<i16>(&device, config, &buffer),
        SampleFormat::U16 => build::<u16>(&device, config, &buffer),
        SampleFormat::I32 => build::<i32>(&device, config, &buffer),
        SampleFormat::I8 => build::<i8>(&device, config, &buffer),
        SampleFormat::U8 => build::<u8>(&device, config, &buffer),
        SampleFormat::F64 => build::<f64>(&device, config, &buffer),
        other => return Err(mic_error(format!("sample format {other} is not read"))),
    }
    .map_err(|e| mic_error(e.to_string()))?;
    stream.play().map_err(|e| mic_error(e.to_string()))?;
    tracing::info!(device = %device_name, rate_hz, channels, "microphone open");
    Ok((
        stream,
        StreamInfo {
            buffer,
            device: device_name,
            rate_hz,
            channels,
        },
    ))
}

fn build<T>(
    device: &cpal::Device,
    config: cpal::StreamConfig,
    buffer: &Arc<CaptureBuffer>,
) -> Result<cpal::Stream, cpal::Error>
where
    T: SizedSample,
    f32: FromSample<T>,
{
    let buffer = Arc::clone(buffer);
    let mut scratch: Vec<f32> = Vec::new();
    device.build_input_stream::<T, _, _>(
        config,
        move |data: &[T], _| {
            scratch.clear();
            scratch.extend(data.iter().map(|s| s.to_sample::<f32>()));
            buffer.push(&scratch);
        },
        |e| tracing::warn!("microphone stream: {e}"),
        None,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_kept_only_while_push_to_talk_is_held() {
        let b = CaptureBuffer::new(100);
        b.push(&[0.5; 10]);
        assert_eq!(b.held(), 0, "not recording yet");
        b.start();
        b.push(&[0.5; 10]);
        let (held, capped) = b.stop();
        assert_eq!(held.len(), 10);
        assert!(!capped);
        b.push(&[0.5; 10]);
        assert_eq!(b.held(), 0, "released");
    }

    #[test]
    fn an_utterance_past_the_cap_is_cut_and_says_so() {
        let b = CaptureBuffer::new(25);
        b.start();
        for _ in 0..5 {
            b.push(&[0.1; 10]);
        }
        let (held, capped) = b.stop();
        assert_eq!(held.len(), 25);
        assert!(capped);
        b.start();
        assert!(b.stop().0.is_empty(), "a new utterance starts empty");
    }

    #[test]
    fn the_level_meter_follows_the_latest_samples() {
        let b = CaptureBuffer::new(10);
        assert_eq!(b.level_dbfs(), -100.0);
        b.push(&[0.5, -0.5, 0.5, -0.5]);
        assert!((b.level_dbfs() - 20.0 * 0.5_f32.log10()).abs() < 0.01);
    }
}
