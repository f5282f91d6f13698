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
    /// Per message ID: wrong counters less good ones, floored at 0 (as
    /// openpilot's panda keeps it).
    wrong_counters: BTreeMap<u32, u32>,
    /// Wrong counters on one message that revoke control; None: never.
    counter_budget: Option<u32>,
}

impl RxChecker {
    pub fn new(dbc: Dbc) -> RxChecker {
        RxChecker {
            dbc,
            last_counter: BTreeMap::new(),
            faults: BTreeMap::new(),
            wrong_counters: BTreeMap::new(),
            counter_budget: None,
        }
    }

    /// Control is revoked once one message has had this many more wrong
    /// counters than good ones.
    pub fn with_counter_budget(mut self, budget: u32) -> RxChecker {
        self.counter_budget = Some(budget.max(1));
        self
    }

    /// The message whose wrong counters have spent the budget, if one has.
    pub fn counter_budget_spent(&self) -> Option<u32> {
        let budget = self.counter_budget?;
        self.wrong_counters
            .iter()
            .find(|(_, n)| **n >= budget)
            .map(|(id, _)| *id)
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
            let wrong = self.wrong_counters.entry(frame.id).or_default();
            if self.last_counter.get(&frame.id) == Some(&c) {
                *wrong += 1;
                return FrameCheck::Dropped(FrameFault::StaleCounter);
            }
            *wrong = wrong.saturating_sub(1);
            self.last_counter.insert(frame.id, c);
        }
        FrameCheck::Accepted(values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn speed_frame(dbc: &Dbc, counter: u8) -> CanFrame {
        encode_counted(dbc, "VEHICLE_SPEED", &[("VEHICLE_SPEED", 10.0)], counter).unwrap()
    }

    /// Known answers worked by hand from the rule in `checksum`'s comment: a
    /// checksum that is wrong but agrees with itself on both ends would pass
    /// every round-trip test (cargo-mutants found 12 such mutants).
    #[test]
    fn the_checksum_has_known_answers() {
        // 0x04 + 0x02 + 0x03 + 0x05 = 0x0E, NOT: 0xF1; the checksum byte's
        // own content does not count.
        assert_eq!(checksum(0x204, &[0x03, 0x05, 0x00], 2), 0xF1);
        assert_eq!(checksum(0x204, &[0x03, 0x05, 0x77], 2), 0xF1);
        // 0xFF + 0x01 + 0xFF + 0xFF + 0x20 = 0x31E, modulo 256 0x1E, NOT: 0xE1.
        assert_eq!(checksum(0x1FF, &[0xFF, 0xFF, 0xAA, 0x20], 2), 0xE1);
    }

    /// The checksum goes where the DBC puts CHECKSUM, and every dropped
    /// frame is counted by its fault.
    #[test]
    fn a_counted_frame_carries_its_checksum_in_the_dbc_byte() {
        let dbc = Dbc::shipped().unwrap();
        // DBW_STATUS, 516 = 0x204: DBW_READY bit 0, COUNTER bits 8-11,
        // CHECKSUM byte 2. 0x04 + 0x02 + 0x01 + 0x03 = 0x0A, NOT: 0xF5.
        let f = encode_counted(&dbc, "DBW_STATUS", &[("DBW_READY", 1.0)], 3).unwrap();
        assert_eq!(f.data, [0x01, 0x03, 0xF5]);
        let mut rx = RxChecker::new(dbc);
        let mut bad = f.clone();
        bad.data[0] ^= 0x02;
        assert_eq!(rx.check(&bad), FrameCheck::Dropped(FrameFault::BadChecksum));
        assert_eq!(rx.check(&bad), FrameCheck::Dropped(FrameFault::BadChecksum));
        assert!(matches!(rx.check(&f), FrameCheck::Accepted(_)));
        assert_eq!(rx.check(&f), FrameCheck::Dropped(FrameFault::StaleCounter));
        assert_eq!(rx.faults.get(&FrameFault::BadChecksum), Some(&2));
        assert_eq!(rx.faults.get(&FrameFault::StaleCounter), Some(&1));
    }

    #[test]
    fn a_stuck_counter_spends_the_budget_and_sporadic_ones_do_not() {
        let dbc = Dbc::shipped().unwrap();
        let mut rx = RxChecker::new(dbc.clone()).with_counter_budget(5);
        let stuck = speed_frame(&dbc, 3);
        assert!(matches!(rx.check(&stuck), FrameCheck::Accepted(_)));
        for n in 1..=5 {
            assert_eq!(rx.counter_budget_spent(), None, "after {} wrong", n - 1);
            assert_eq!(
                rx.check(&stuck),
                FrameCheck::Dropped(FrameFault::StaleCounter)
            );
        }
        assert_eq!(rx.counter_budget_spent(), Some(stuck.id));
        // A good frame, then a repeat of it, over and over: one wrong for
        // every good one never adds up.
        let mut rx = RxChecker::new(dbc.clone()).with_counter_budget(5);
        for k in 0..200u32 {
            let f = speed_frame(&dbc, (k % 16) as u8);
            assert!(matches!(rx.check(&f), FrameCheck::Accepted(_)));
            assert_eq!(rx.check(&f), FrameCheck::Dropped(FrameFault::StaleCounter));
        }
        assert_eq!(rx.counter_budget_spent(), None);
    }
}
