//! The speech process's wire format, over its stdin and stdout.
//!
//! The process starts, loads its model and writes one [`Reply`] line: `ready`
//! or `error`. Then, for each request, the client writes one JSON line
//! [`AudioHeader`] followed by `frames` little-endian f32 samples (16 kHz
//! mono, already prepared), and the process answers one JSON line: `segments`
//! or `error`. End of input ends the process.

use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};

use super::{Segment, SpeechError};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct AudioHeader {
    pub frames: usize,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Reply {
    Ready {
        model: String,
        load_ms: f64,
    },
    Segments {
        segments: Vec<Segment>,
        transcribe_ms: f64,
    },
    Error(SpeechError),
}

/// The most samples one request may carry: `max_file_s` at 16 kHz is 4.8 M;
/// this bounds what a corrupt header can make the process allocate.
pub const MAX_FRAMES: usize = 16_000 * 600;

fn io_error(e: impl std::fmt::Display) -> SpeechError {
    SpeechError::Process { why: e.to_string() }
}

pub fn write_line<W: Write, T: Serialize>(out: &mut W, value: &T) -> Result<(), SpeechError> {
    let line = serde_json::to_string(value).map_err(io_error)?;
    writeln!(out, "{line}").map_err(io_error)?;
    out.flush().map_err(io_error)
}

/// One JSON line; `None` at end of input.
pub fn read_line<R: BufRead, T: for<'de> Deserialize<'de>>(
    input: &mut R,
) -> Result<Option<T>, SpeechError> {
    let mut line = String::new();
    if input.read_line(&mut line).map_err(io_error)? == 0 {
        return Ok(None);
    }
    serde_json::from_str(line.trim_end())
        .map(Some)
        .map_err(|e| io_error(format!("unreadable line {:?}: {e}", line.trim_end())))
}

pub fn write_audio<W: Write>(out: &mut W, samples: &[f32]) -> Result<(), SpeechError> {
    let header = AudioHeader {
        frames: samples.len(),
    };
    let line = serde_json::to_string(&header).map_err(io_error)?;
    writeln!(out, "{line}").map_err(io_error)?;
    let mut bytes = Vec::with_capacity(samples.len() * 4);
    for s in samples {
        bytes.extend_from_slice(&s.to_le_bytes());
    }
    out.write_all(&bytes).map_err(io_error)?;
    out.flush().map_err(io_error)
}

/// One request's samples; `None` at end of input.
pub fn read_audio<R: BufRead>(input: &mut R) -> Result<Option<Vec<f32>>, SpeechError> {
    let Some(header) = read_line::<_, AudioHeader>(input)? else {
        return Ok(None);
    };
    if header.frames > MAX_FRAMES {
        return Err(io_error(format!(
            "a request of {} samples (at most {MAX_FRAMES})",
            header.frames
        )));
    }
    let mut bytes = vec![0u8; header.frames * 4];
    input.read_exact(&mut bytes).map_err(io_error)?;
    Ok(Some(
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn audio_and_replies_round_trip() {
        let mut wire = Vec::new();
        write_audio(&mut wire, &[0.25, -1.0, 0.5]).unwrap();
        write_line(
            &mut wire,
            &Reply::Error(SpeechError::NoSpeech { peak_dbfs: -80.0 }),
        )
        .unwrap();
        let mut input = std::io::Cursor::new(wire);
        assert_eq!(read_audio(&mut input).unwrap(), Some(vec![0.25, -1.0, 0.5]));
        let reply: Reply = read_line(&mut input).unwrap().unwrap();
        assert_eq!(
            reply,
            Reply::Error(SpeechError::NoSpeech { peak_dbfs: -80.0 })
        );
        assert_eq!(read_audio(&mut input).unwrap(), None);
    }

    #[test]
    fn a_header_asking_for_too_much_is_refused_before_allocating() {
        let mut input = std::io::Cursor::new(b"{\"frames\":999999999999}\n".to_vec());
        assert!(read_audio(&mut input).is_err());
    }

    #[test]
    fn a_request_cut_short_is_an_error_not_a_hang() {
        let mut input = std::io::Cursor::new(b"{\"frames\":10}\n\0\0\0\0".to_vec());
        assert!(read_audio(&mut input).is_err());
    }
}
