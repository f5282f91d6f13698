//! The live loop's real-time mode on Linux: the loop's own thread at a
//! SCHED_FIFO priority, so that an on-board language model, the memory and
//! the screen on the same cores cannot push a control period back, and the
//! process's memory locked, so that a page fault cannot either. Each where
//! the system allows it: without the privilege (CAP_SYS_NICE, a memlock
//! limit) the loop runs as before and says why.

use serde::Serialize;

use crate::domain::percentile;

/// What was asked for, from `assets/vehicle/safety.toml` (`[realtime]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority, 1 (lowest) to 99.
    pub priority: i32,
    /// Lock the process's pages (current and future) in memory.
    pub lock_memory: bool,
}

/// What the system granted.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RealtimeStatus {
    /// The priority the loop's thread runs at, or why it could not.
    pub priority: Result<i32, String>,
    /// Whether memory is locked, or why not.
    pub memory_locked: Result<(), String>,
}

impl RealtimeStatus {
    /// One line for the screen and the log.
    pub fn describe(&self) -> String {
        let prio = match &self.priority {
            Ok(p) => format!("SCHED_FIFO priority {p}"),
            Err(e) => format!("normal priority ({e})"),
        };
        let mem = match &self.memory_locked {
            Ok(()) => "memory locked".to_string(),
            Err(e) => format!("memory not locked ({e})"),
        };
        format!("real-time mode: {prio}, {mem}")
    }
}

/// Puts the calling thread at the real-time priority and locks memory, as
/// far as the system allows.
pub fn enter(settings: RealtimeSettings) -> RealtimeStatus {
    let status = RealtimeStatus {
        priority: set_fifo(settings.priority),
        memory_locked: if settings.lock_memory {
            lock_memory()
        } else {
            Err("not asked for".into())
        },
    };
    tracing::info!("{}", status.describe());
    status
}

#[cfg(target_os = "linux")]
fn set_fifo(priority: i32) -> Result<i32, String> {
    // SAFETY: plain libc calls on the current thread with a valid,
    // fully initialised sched_param.
    unsafe {
        let lo = libc::sched_get_priority_min(libc::SCHED_FIFO);
        let hi = libc::sched_get_priority_max(libc::SCHED_FIFO);
        let p = priority.clamp(lo, hi);
        let param = libc::sched_param { sched_priority: p };
        match libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) {
            0 => Ok(p),
            libc::EPERM => Err(
                "not permitted: run as root, or give the binary CAP_SYS_NICE (setcap cap_sys_nice+ep) or an rtprio limit".into(),
            ),
            e => Err(std::io::Error::from_raw_os_error(e).to_string()),
        }
    }
}

#[cfg(target_os = "linux")]
fn lock_memory() -> Result<(), String> {
    // SAFETY: mlockall takes flags only.
    let r = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if r == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        Err(format!(
            "{e}: raise the memlock limit (ulimit -l) or give CAP_IPC_LOCK"
        ))
    }
}

#[cfg(not(target_os = "linux"))]
fn set_fifo(_priority: i32) -> Result<i32, String> {
    Err("real-time priority is implemented for Linux only".into())
}

#[cfg(not(target_os = "linux"))]
fn lock_memory() -> Result<(), String> {
    Err("memory locking is implemented for Linux only".into())
}

/// Period statistics of one run, ms: how far each period was from the
/// nominal one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Jitter {
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Periods that ran past twice the nominal one (a missed deadline).
    pub overruns: u64,
}

impl Jitter {
    /// From each period's absolute error, ms, and the nominal period, ms.
    pub fn of(errors_ms: &[f64], period_ms: f64) -> Jitter {
        if errors_ms.is_empty() {
            return Jitter::default();
        }
        Jitter {
            p50_ms: percentile(errors_ms, 0.5).unwrap_or(0.0),
            p99_ms: percentile(errors_ms, 0.99).unwrap_or(0.0),
            max_ms: errors_ms.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            overruns: errors_ms.iter().filter(|e| **e > period_ms).count() as u64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_percentiles_and_overruns() {
        let errors: Vec<f64> = (0..100).map(|i| i as f64 * 0.1).collect();
        let j = Jitter::of(&errors, 5.0);
        // Nearest rank: the 50th and the 99th of the hundred values.
        assert_eq!(
            (j.p50_ms, j.p99_ms, j.max_ms),
            (errors[49], errors[98], errors[99])
        );
        assert_eq!(j.overruns, 49);
        assert_eq!(Jitter::of(&[], 20.0), Jitter::default());
    }

    #[test]
    fn entering_says_what_it_got() {
        // Whatever this machine allows, the answer is one of the two and
        // says so in words; memory locking is not asked for here.
        let s = enter(RealtimeSettings {
            priority: 10,
            lock_memory: false,
        });
        match &s.priority {
            Ok(p) => assert_eq!(*p, 10),
            Err(e) => assert!(!e.is_empty()),
        }
        assert_eq!(s.memory_locked, Err("not asked for".into()));
        assert!(s.describe().starts_with("real-time mode: "));
    }
}
