use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use thiserror::Error;

use crate::assets;

#[derive(Debug, Error)]
pub enum DbcError {
    #[error("cannot read DBC file {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("DBC {path} does not parse: {message}")]
    Parse { path: String, message: String },
    #[error("DBC {path}: {message}")]
    Invalid { path: String, message: String },
    #[error("no message named {0} in the DBC")]
    UnknownMessage(String),
    #[error("no message with ID 0x{0:X} in the DBC")]
    UnknownId(u32),
    #[error("message {message} has no signal {signal}")]
    UnknownSignal { message: String, signal: String },
    #[error("signal {signal} = {value} is not a finite number")]
    NotFinite { signal: String, value: f64 },
    #[error("frame 0x{id:X} has {got} data bytes, the DBC says {expected}")]
    Length {
        id: u32,
        expected: usize,
        got: usize,
    },
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SignalDef {
    pub name: String,
    pub start_bit: u32,
    pub size: u32,
    pub little_endian: bool,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    pub min: f64,
    pub max: f64,
    pub unit: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MessageDef {
    pub id: u32,
    pub extended: bool,
    pub name: String,
    pub size: usize,
    pub signals: Vec<SignalDef>,
    /// The node that sends it (`BO_ … NODE`).
    pub transmitter: Option<String>,
    /// Its period, from the DBC's `GenMsgCycleTime` attribute, ms; None for
    /// messages sent on change or not given one.
    pub cycle_time_ms: Option<u64>,
}

/// One classic CAN frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CanFrame {
    pub id: u32,
    pub extended: bool,
    pub data: Vec<u8>,
}

#[derive(Debug, Clone)]
pub struct Dbc {
    messages: Vec<MessageDef>,
}

/// Bit positions a signal occupies, most significant bit first, in the DBC's
/// numbering (byte * 8 + bit, bit 0 = least significant bit of the byte).
fn bit_positions(s: &SignalDef) -> Vec<u32> {
    let mut out = Vec::with_capacity(s.size as usize);
    if s.little_endian {
        // Intel: start_bit is the LSB; bits ascend.
        for i in (0..s.size).rev() {
            out.push(s.start_bit + i);
        }
    } else {
        // Motorola: start_bit is the MSB; within a byte bits descend, then the
        // next byte's bit 7 ("sawtooth").
        let mut pos = s.start_bit;
        for _ in 0..s.size {
            out.push(pos);
            pos = if pos.is_multiple_of(8) {
                pos + 15
            } else {
                pos - 1
            };
        }
    }
    out
}

impl SignalDef {
    fn raw_limits(&self) -> (i128, i128) {
        if self.signed {
            (-(1i128 << (self.size - 1)), (1i128 << (self.size - 1)) - 1)
        } else {
            (0, (1i128 << self.size) - 1)
        }
    }

    /// Physical value to the raw integer the frame carries (rounded, saturated
    /// to what the bits can hold).
    pub(crate) fn to_raw(&self, value: f64) -> Result<u64, DbcError> {
        if !value.is_finite() {
            return Err(DbcError::NotFinite {
                signal: self.name.clone(),
                value,
            });
        }
        let (lo, hi) = self.raw_limits();
        let raw = ((value - self.offset) / self.factor).round();
        let raw = (raw.clamp(lo as f64, hi as f64)) as i128;
        let mask = (1u128 << self.size) - 1;
        Ok(((raw as u128) & mask) as u64)
    }

    pub(crate) fn physical(&self, raw: u64) -> f64 {
        let v = if self.signed && self.size < 64 && raw & (1 << (self.size - 1)) != 0 {
            raw as i128 - (1i128 << self.size)
        } else {
            raw as i128
        };
        v as f64 * self.factor + self.offset
    }

    pub fn write(&self, data: &mut [u8], raw: u64) {
        for (k, pos) in bit_positions(self).into_iter().enumerate() {
            let bit = (raw >> (self.size as usize - 1 - k)) & 1;
            let (byte, b) = ((pos / 8) as usize, pos % 8);
            if byte < data.len() {
                data[byte] = (data[byte] & !(1 << b)) | ((bit as u8) << b);
            }
        }
    }

    pub fn read(&self, data: &[u8]) -> u64 {
        let mut raw = 0u64;
        for pos in bit_positions(self) {
            let (byte, b) = ((pos / 8) as usize, pos % 8);
            let bit = data.get(byte).map_or(0, |v| (v >> b) & 1);
            raw = (raw << 1) | bit as u64;
        }
        raw
    }
}

fn numeric(v: &can_dbc::NumericValue) -> f64 {
    match v {
        can_dbc::NumericValue::Uint(u) => *u as f64,
        can_dbc::NumericValue::Int(i) => *i as f64,
        can_dbc::NumericValue::Double(d) => *d,
    }
}

impl Dbc {
    /// The shipped `assets/can/drivetune_dbw.dbc`.
    pub fn shipped() -> Result<Dbc, DbcError> {
        Dbc::parse(assets::DBC.0, assets::DBC.1)
    }

    pub fn read(path: &Path) -> Result<Dbc, DbcError> {
        let text = std::fs::read_to_string(path).map_err(|source| DbcError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Dbc::parse(&path.display().to_string(), &text)
    }

    pub fn parse(path: &str, text: &str) -> Result<Dbc, DbcError> {
        let parsed = can_dbc::Dbc::try_from(text).map_err(|e| DbcError::Parse {
            path: path.to_string(),
            message: format!("{e:?}"),
        })?;
        let invalid = |message: String| DbcError::Invalid {
            path: path.to_string(),
            message,
        };
        let mut messages = Vec::new();
        for m in &parsed.messages {
            let (id, extended) = match m.id {
                can_dbc::MessageId::Standard(id) => (id as u32, false),
                can_dbc::MessageId::Extended(id) => (id, true),
            };
            let size = m.size as usize;
            if size > 8 {
                return Err(invalid(format!(
                    "{}: {} bytes; classic CAN frames carry at most 8",
                    m.name, size
                )));
            }
            let mut signals = Vec::new();
            let mut used = vec![false; size * 8];
            for s in &m.signals {
                let def = SignalDef {
                    name: s.name.clone(),
                    start_bit: s.start_bit as u32,
                    size: s.size as u32,
                    little_endian: matches!(s.byte_order, can_dbc::ByteOrder::LittleEndian),
                    signed: matches!(s.value_type, can_dbc::ValueType::Signed),
                    factor: s.factor,
                    offset: s.offset,
                    min: numeric(&s.min),
                    max: numeric(&s.max),
                    unit: s.unit.clone(),
                };
                if def.size == 0 || def.size > 64 || def.factor == 0.0 {
                    return Err(invalid(format!(
                        "{}.{}: size 1-64 and a non-zero factor are required",
                        m.name, def.name
                    )));
                }
                for pos in bit_positions(&def) {
                    let p = pos as usize;
                    if p >= used.len() {
                        return Err(invalid(format!(
                            "{}.{} runs past the {}-byte frame",
                            m.name, def.name, size
                        )));
                    }
                    if used[p] {
                        return Err(invalid(format!(
                            "{}.{} overlaps another signal",
                            m.name, def.name
                        )));
                    }
                    used[p] = true;
                }
                signals.push(def);
            }
            let cycle_time_ms = match parsed.message_attribute(m.id, "GenMsgCycleTime") {
                Some(can_dbc::AttributeValue::Uint(ms)) => Some(*ms),
                Some(can_dbc::AttributeValue::Int(ms)) if *ms >= 0 => Some(*ms as u64),
                Some(can_dbc::AttributeValue::Double(ms)) if *ms >= 0.0 => Some(*ms as u64),
                None => None,
                Some(other) => {
                    return Err(invalid(format!(
                        "{}: GenMsgCycleTime {other:?} is not a period in ms",
                        m.name
                    )));
                }
            }
            .filter(|ms| *ms > 0);
            messages.push(MessageDef {
                id,
                extended,
                name: m.name.clone(),
                size,
                signals,
                transmitter: m.transmitter.clone(),
                cycle_time_ms,
            });
        }
        Ok(Dbc { messages })
    }

    pub fn messages(&self) -> &[MessageDef] {
        &self.messages
    }

    pub fn message(&self, name: &str) -> Result<&MessageDef, DbcError> {
        self.messages
            .iter()
            .find(|m| m.name == name)
            .ok_or_else(|| DbcError::UnknownMessage(name.to_string()))
    }

    pub(crate) fn message_by_id(&self, id: u32) -> Result<&MessageDef, DbcError> {
        self.messages
            .iter()
            .find(|m| m.id == id)
            .ok_or(DbcError::UnknownId(id))
    }

    /// Encodes a message from (signal, physical value) pairs; signals not
    /// given are sent as raw 0. Nothing is allocated but the frame's bytes.
    pub fn encode(&self, name: &str, values: &[(&str, f64)]) -> Result<CanFrame, DbcError> {
        let m = self.message(name)?;
        let mut frame = CanFrame {
            id: m.id,
            extended: m.extended,
            data: vec![0u8; m.size],
        };
        for (signal, value) in values {
            write_signal(m, &mut frame.data, signal, *value)?;
        }
        Ok(frame)
    }

    /// The message a frame is, checked for its length.
    fn message_of(&self, frame: &CanFrame) -> Result<&MessageDef, DbcError> {
        let m = self.message_by_id(frame.id)?;
        if frame.data.len() != m.size {
            return Err(DbcError::Length {
                id: frame.id,
                expected: m.size,
                got: frame.data.len(),
            });
        }
        Ok(m)
    }

    /// Sets one signal of an encoded frame of this DBC.
    pub(crate) fn set_signal(
        &self,
        frame: &mut CanFrame,
        signal: &str,
        value: f64,
    ) -> Result<(), DbcError> {
        let m = self.message_of(frame)?;
        write_signal(m, &mut frame.data, signal, value)
    }

    /// Decodes a frame into (message name, physical value per signal).
    pub fn decode(
        &self,
        frame: &CanFrame,
    ) -> Result<(&MessageDef, BTreeMap<String, f64>), DbcError> {
        let m = self.message_of(frame)?;
        let values = m
            .signals
            .iter()
            .map(|s| (s.name.clone(), s.physical(s.read(&frame.data))))
            .collect();
        Ok((m, values))
    }
}

fn write_signal(m: &MessageDef, data: &mut [u8], signal: &str, value: f64) -> Result<(), DbcError> {
    let s = m
        .signals
        .iter()
        .find(|s| s.name == signal)
        .ok_or_else(|| DbcError::UnknownSignal {
            message: m.name.clone(),
            signal: signal.to_string(),
        })?;
    s.write(data, s.to_raw(value)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_dbc_has_the_drive_by_wire_messages() {
        let dbc = Dbc::shipped().unwrap();
        for name in [
            "DBW_ENABLE",
            "ACCEL_CMD",
            "BRAKE_CMD",
            "STEER_CMD",
            "VEHICLE_SPEED",
            "WHEEL_SPEEDS",
            "IMU",
            "STEER_FEEDBACK",
            "DBW_STATUS",
        ] {
            dbc.message(name).unwrap();
        }
        for name in ["DBW_ENABLE", "ACCEL_CMD", "BRAKE_CMD", "STEER_CMD"] {
            let m = dbc.message(name).unwrap();
            assert!(
                m.signals.iter().any(|s| s.name == "COUNTER")
                    && m.signals.iter().any(|s| s.name == "CHECKSUM"),
                "{name}"
            );
        }
    }

    #[test]
    fn little_endian_signed_round_trip_and_layout() {
        let dbc = Dbc::shipped().unwrap();
        let vals = [("ACCEL_CMD", -1.234), ("COUNTER", 9.0)];
        let f = dbc.encode("ACCEL_CMD", &vals).unwrap();
        // -1234 = 0xFB2E little-endian in bytes 0..2; counter 9 in byte 6's low nibble.
        assert_eq!(f.id, 0x110);
        assert_eq!(&f.data[..2], &[0x2E, 0xFB]);
        assert_eq!(f.data[6], 0x09);
        let (_, back) = dbc.decode(&f).unwrap();
        assert!((back["ACCEL_CMD"] + 1.234).abs() < 1e-9);
        assert_eq!(back["COUNTER"], 9.0);
    }

    #[test]
    fn big_endian_layout_matches_the_dbc_convention() {
        let dbc = Dbc::shipped().unwrap();
        let vals = [("VEHICLE_SPEED", 13.89), ("COUNTER", 5.0)];
        let f = dbc.encode("VEHICLE_SPEED", &vals).unwrap();
        // 1389 = 0x056D, Motorola from bit 7: byte 0 = 0x05, byte 1 = 0x6D.
        assert_eq!(&f.data[..2], &[0x05, 0x6D]);
        // COUNTER 19|4 big-endian: bits 19..16 of byte 2.
        assert_eq!(f.data[2], 0x05);
        let (_, back) = dbc.decode(&f).unwrap();
        assert!((back["VEHICLE_SPEED"] - 13.89).abs() < 1e-9);
    }

    #[test]
    fn saturates_and_rejects_bad_values() {
        let dbc = Dbc::shipped().unwrap();
        let f = dbc.encode("ACCEL_CMD", &[("ACCEL_CMD", 1e9)]).unwrap();
        assert!((dbc.decode(&f).unwrap().1["ACCEL_CMD"] - 32.767).abs() < 1e-9);
        assert!(matches!(
            dbc.encode("ACCEL_CMD", &[("ACCEL_CMD", f64::NAN)]),
            Err(DbcError::NotFinite { .. })
        ));
        assert!(dbc.encode("NOPE", &[]).is_err());
        assert!(dbc.encode("ACCEL_CMD", &[("X", 1.0)]).is_err());
        let short = CanFrame {
            id: 0x110,
            extended: false,
            data: vec![0; 3],
        };
        assert!(matches!(dbc.decode(&short), Err(DbcError::Length { .. })));
        let unknown = CanFrame {
            id: 0x7FF,
            extended: false,
            data: vec![0; 8],
        };
        assert!(matches!(
            dbc.decode(&unknown),
            Err(DbcError::UnknownId(0x7FF))
        ));
    }

    #[test]
    fn rejects_overlapping_signals() {
        let text = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 1 M: 2 A\n SG_ X : 0|8@1+ (1,0) [0|255] \"\" A\n SG_ Y : 4|8@1+ (1,0) [0|255] \"\" A\n";
        let e = Dbc::parse("t.dbc", text).unwrap_err().to_string();
        assert!(e.contains("overlaps"), "{e}");
    }
}
