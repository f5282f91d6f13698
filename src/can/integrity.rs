//! Message integrity on the drive-by-wire bus: every counted frame carries a
//! checksum and a rolling counter, and every received frame is checked for a
//! known ID, its length, its checksum and a counter that moved on.

use std::collections::BTreeMap;

use super::{CanFrame, Dbc, DbcError};

/// The checksum every counted frame carries: the bitwise NOT of the sum of
/// the ID's two low bytes and every data byte except the checksum byte (the
/// last byte of the frame in our DBC), modulo 256.
pub fn checksum(id: u32, data: &[u8], checksum_byte: usize) -> u8 {
    let mut sum = (id & 0xFF) + ((id >> 8) & 0xFF);
    for (i, b) in data.iter().enumerate() {
        if i != checksum_byte {
            sum += *b as u32;
        }
    }
    !(sum as u8)
}

fn checksum_byte(dbc: &Dbc, id: u32) -> Option<usize> {
    let m = dbc.message_by_id(id).ok()?;
    let s = m.signals.iter().find(|s| s.name == "CHECKSUM")?;
    // Our DBC keeps CHECKSUM as one whole byte; its byte index:
    Some((s.start_bit / 8) as usize)
}

/// Encodes a message with its rolling counter and stamps its checksum.
pub(crate) fn encode_counted(
    dbc: &Dbc,
    name: &str,
    values: &[(&str, f64)],
    counter: u8,
) -> Result<CanFrame, DbcError> {
    let mut f = dbc.encode(name, values)?;
    dbc.set_signal(&mut f, "COUNTER", counter as f64)?;
    if let Some(cb) = checksum_byte(dbc, f.id) {
        f.data[cb] = checksum(f.id, &f.data, cb);
    }
    Ok(f)
}

/// Why an incoming frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FrameFault {
    UnknownId,
    WrongLength,
    BadChecksum,
    StaleCounter,
}

#[derive(Debug, Clone, PartialEq)]
pub enum FrameCheck {
    Accepted(BTreeMap<String, f64>),
    Dropped(FrameFault),
}

/// Checks every incoming frame: known ID, length, checksum, and a counter that
/// moved on since the last frame of that ID. Faults are counted, not fatal.
pub struct RxChecker {
    dbc: Dbc,
    last_counter: BTreeMap<u32, u8>,
    pub faults: BTreeMap<FrameFault, u64>,
}

impl RxChecker {
    pub fn new(dbc: Dbc) -> RxChecker {
        RxChecker {
            dbc,
            last_counter: BTreeMap::new(),
            faults: BTreeMap::new(),
        }
    }

    pub fn check(&mut self, frame: &CanFrame) -> FrameCheck {
        let verdict = self.verdict(frame);
        if let FrameCheck::Dropped(f) = &verdict {
            *self.faults.entry(*f).or_default() += 1;
        }
        verdict
    }

    fn verdict(&mut self, frame: &CanFrame) -> FrameCheck {
        let values = match self.dbc.decode(frame) {
            Ok((_, v)) => v,
            Err(DbcError::Length { .. }) => return FrameCheck::Dropped(FrameFault::WrongLength),
            Err(_) => return FrameCheck::Dropped(FrameFault::UnknownId),
        };
        if let Some(cb) = checksum_byte(&self.dbc, frame.id)
            && frame.data[cb] != checksum(frame.id, &frame.data, cb)
        {
            return FrameCheck::Dropped(FrameFault::BadChecksum);
        }
        if let Some(&c) = values.get("COUNTER") {
            let c = c as u8;
            if self.last_counter.get(&frame.id) == Some(&c) {
                return FrameCheck::Dropped(FrameFault::StaleCounter);
            }
            self.last_counter.insert(frame.id, c);
        }
        FrameCheck::Accepted(values)
    }
}
