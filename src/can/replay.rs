//! Replay of a candump log onto a link, with the log's own timing (scaled),
//! so a recorded trip can be played back to a tool or another node.

use std::io::BufRead;
use std::time::{Duration, Instant};

use thiserror::Error;

use super::candump::parse_line;
use super::transport::{CanTransport, TransportError};

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error("reading the log: {0}")]
    Read(#[from] std::io::Error),
    #[error("sending frame of line {line}: {source}")]
    Send {
        line: usize,
        #[source]
        source: TransportError,
    },
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayStats {
    pub sent: u64,
    /// Lines that were not candump frames: (line number, why), the first few.
    pub skipped: Vec<(usize, String)>,
    pub skipped_total: u64,
    /// Log time from the first to the last frame sent, s.
    pub span_s: f64,
}

/// How many malformed lines are described in the stats (all are counted).
const SKIPPED_DESCRIBED: usize = 10;

/// Sends every frame of `log` (optionally only those of `interface`) to
/// `link`. `speed` scales the log's time: 1 = as recorded, 2 = twice as
/// fast, 0 = as fast as the link takes them. Malformed lines are skipped and
/// reported, not fatal: one bad line should not cost the rest of a log.
pub fn replay(
    log: impl BufRead,
    link: &mut dyn CanTransport,
    speed: f64,
    interface: Option<&str>,
) -> Result<ReplayStats, ReplayError> {
    let mut stats = ReplayStats::default();
    let start = Instant::now();
    let mut first_ts: Option<f64> = None;
    for (n, line) in log.lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let logged = match parse_line(&line) {
            Ok(l) => l,
            Err(e) => {
                stats.skipped_total += 1;
                if stats.skipped.len() < SKIPPED_DESCRIBED {
                    stats.skipped.push((n + 1, e.to_string()));
                }
                continue;
            }
        };
        if interface.is_some_and(|i| i != logged.interface) {
            continue;
        }
        let t0 = *first_ts.get_or_insert(logged.timestamp);
        let offset = (logged.timestamp - t0).max(0.0);
        if speed > 0.0 && offset.is_finite() {
            let due = start + Duration::from_secs_f64(offset / speed);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        link.send(&logged.frame)
            .map_err(|source| ReplayError::Send {
                line: n + 1,
                source,
            })?;
        stats.sent += 1;
        stats.span_s = offset;
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::transport::in_process_pair;

    #[test]
    fn replays_frames_in_order_and_skips_bad_lines() {
        let log = "(10.000000) can0 100#01\n\
                   garbage\n\
                   (10.050000) vcan1 7FF#\n\
                   (10.100000) can0 205#DEADBEEF\n";
        let (mut a, mut b) = in_process_pair();
        let start = Instant::now();
        let stats = replay(log.as_bytes(), &mut a, 1.0, None).unwrap();
        assert!(
            start.elapsed() >= Duration::from_millis(95),
            "paced by the log"
        );
        assert_eq!(stats.sent, 3);
        assert_eq!(stats.skipped_total, 1);
        assert_eq!(stats.skipped[0].0, 2);
        assert!((stats.span_s - 0.1).abs() < 1e-9);
        let ids: Vec<u32> = std::iter::from_fn(|| b.recv(Duration::from_millis(10)).unwrap())
            .map(|f| f.id)
            .collect();
        assert_eq!(ids, vec![0x100, 0x7FF, 0x205]);

        let only = replay(log.as_bytes(), &mut a, 0.0, Some("can0")).unwrap();
        assert_eq!(only.sent, 2);
    }
}
