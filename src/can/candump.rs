//! The candump log format (`(1700000000.123456) can0 123#DEADBEEF`), as
//! can-utils writes it and python-can reads it.

use thiserror::Error;

use super::CanFrame;

#[derive(Debug, Error, PartialEq)]
pub enum CandumpError {
    #[error("not a candump line (expected `(SECONDS) IFACE ID#DATA`): {0}")]
    Shape(String),
    #[error("bad CAN ID '{0}'")]
    Id(String),
    #[error("bad data '{0}' (an even number of hex digits, at most 8 bytes)")]
    Data(String),
}

/// One logged frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFrame {
    pub timestamp: f64,
    pub interface: String,
    pub frame: CanFrame,
}

pub fn format_line(timestamp: f64, interface: &str, frame: &CanFrame) -> String {
    let id = if frame.extended {
        format!("{:08X}", frame.id)
    } else {
        format!("{:03X}", frame.id)
    };
    let data: String = frame.data.iter().map(|b| format!("{b:02X}")).collect();
    format!("({timestamp:.6}) {interface} {id}#{data}")
}

pub fn parse_line(line: &str) -> Result<LoggedFrame, CandumpError> {
    let shape = || CandumpError::Shape(line.to_string());
    let mut parts = line.split_whitespace();
    let ts = parts.next().ok_or_else(shape)?;
    let interface = parts.next().ok_or_else(shape)?;
    let body = parts.next().ok_or_else(shape)?;
    let timestamp: f64 = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .and_then(|t| t.parse().ok())
        .ok_or_else(shape)?;
    let (id_text, data_text) = body.split_once('#').ok_or_else(shape)?;
    let id = u32::from_str_radix(id_text, 16).map_err(|_| CandumpError::Id(id_text.to_string()))?;
    let extended = id_text.len() > 3;
    if (!extended && id > 0x7FF) || id > 0x1FFF_FFFF {
        return Err(CandumpError::Id(id_text.to_string()));
    }
    if data_text.len() % 2 != 0 || data_text.len() > 16 {
        return Err(CandumpError::Data(data_text.to_string()));
    }
    let data = (0..data_text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data_text[i..i + 2], 16))
        .collect::<Result<Vec<u8>, _>>()
        .map_err(|_| CandumpError::Data(data_text.to_string()))?;
    Ok(LoggedFrame {
        timestamp,
        interface: interface.to_string(),
        frame: CanFrame { id, extended, data },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_standard_and_extended_frames() {
        let f = CanFrame {
            id: 0x123,
            extended: false,
            data: vec![0xDE, 0xAD, 0xBE, 0xEF],
        };
        let line = format_line(1700000000.123456, "can0", &f);
        assert_eq!(line, "(1700000000.123456) can0 123#DEADBEEF");
        assert_eq!(parse_line(&line).unwrap().frame, f);
        let x = CanFrame {
            id: 0x18DAF110,
            extended: true,
            data: vec![],
        };
        let line = format_line(1.5, "vcan0", &x);
        assert_eq!(line, "(1.500000) vcan0 18DAF110#");
        assert_eq!(parse_line(&line).unwrap().frame, x);
    }

    #[test]
    fn rejects_malformed_lines() {
        assert!(matches!(parse_line("hello"), Err(CandumpError::Shape(_))));
        assert!(matches!(
            parse_line("(1.0) can0 XYZ#00"),
            Err(CandumpError::Id(_))
        ));
        assert!(matches!(
            parse_line("(1.0) can0 800#00"),
            Err(CandumpError::Id(_))
        ));
        assert!(matches!(
            parse_line("(1.0) can0 123#0"),
            Err(CandumpError::Data(_))
        ));
        assert!(matches!(
            parse_line("(1.0) can0 123#000000000000000000"),
            Err(CandumpError::Data(_))
        ));
    }
}
