//! `drivetune can`: decode, encode and replay CAN frames through the DBC.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

#[derive(Subcommand)]
pub(crate) enum CanCommand {
    /// candump lines in (LOG or standard input) -> one decoded JSON object per frame out.
    Decode {
        /// DBC file (default: the shipped assets/can/drivetune_dbw.dbc).
        #[arg(long)]
        dbc: Option<PathBuf>,
        log: Option<PathBuf>,
    },
    /// JSON lines {"message": NAME, "signals": {...}} on standard input -> candump lines out.
    Encode {
        #[arg(long)]
        dbc: Option<PathBuf>,
        /// Interface name written into the candump lines.
        #[arg(long, default_value = "can0")]
        interface: String,
    },
    /// Play a candump log (LOG or standard input) onto a CAN link with its recorded timing.
    Replay {
        /// Where the frames go: udp:HOST:PORT or socketcan:IFACE.
        #[arg(long)]
        can: String,
        /// Time scale: 1 = as recorded, 2 = twice as fast, 0 = as fast as the link takes them.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Only the frames logged on this interface.
        #[arg(long)]
        interface: Option<String>,
        log: Option<PathBuf>,
    },
}

pub(crate) fn load_dbc(path: &Option<PathBuf>) -> Result<drivetune::can::Dbc> {
    Ok(match path {
        Some(p) => drivetune::can::Dbc::read(p)?,
        None => drivetune::can::Dbc::shipped()?,
    })
}

pub(crate) fn log_or_stdin(log: &Option<PathBuf>) -> Result<Box<dyn std::io::BufRead>> {
    Ok(match log {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("cannot open {}", p.display()))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    })
}

/// Every input line gives one output line: a decoded frame, or an error object
/// naming the line, so nothing is silently dropped.
pub(crate) fn can(cmd: CanCommand) -> Result<()> {
    use std::io::BufRead;
    let mut out = std::io::stdout().lock();
    match cmd {
        CanCommand::Decode { dbc, log } => {
            let dbc = load_dbc(&dbc)?;
            for (n, line) in log_or_stdin(&log)?.lines().enumerate() {
                let line = line?;
                if line.trim().is_empty() {
                    continue;
                }
                let v = match drivetune::can::parse_line(&line) {
                    Ok(lf) => match dbc.decode(&lf.frame) {
                        Ok((m, signals)) => serde_json::json!({
                            "timestamp": lf.timestamp, "interface": lf.interface,
                            "id": lf.frame.id, "message": m.name, "signals": signals,
                        }),
                        Err(e) => {
                            serde_json::json!({"line": n + 1, "id": lf.frame.id, "error": e.to_string()})
                        }
                    },
                    Err(e) => serde_json::json!({"line": n + 1, "error": e.to_string()}),
                };
                writeln!(out, "{v}")?;
            }
        }
        CanCommand::Encode { dbc, interface } => {
            #[derive(serde::Deserialize)]
            struct Request {
                message: String,
                #[serde(default)]
                signals: std::collections::BTreeMap<String, f64>,
                timestamp: Option<f64>,
            }
            let dbc = load_dbc(&dbc)?;
            let mut failed = 0usize;
            for (n, line) in std::io::stdin().lock().lines().enumerate() {
                let line = line?;
                if line.trim().is_empty() {
                    continue;
                }
                let frame = serde_json::from_str::<Request>(&line)
                    .map_err(anyhow::Error::from)
                    .and_then(|r| {
                        Ok((
                            r.timestamp,
                            dbc.encode(&r.message, &signal_pairs(&r.signals))?,
                        ))
                    });
                match frame {
                    Ok((ts, f)) => writeln!(
                        out,
                        "{}",
                        drivetune::can::format_line(ts.unwrap_or(n as f64 * 0.01), &interface, &f)
                    )?,
                    Err(e) => {
                        failed += 1;
                        eprintln!("line {}: {e}", n + 1);
                    }
                }
            }
            if failed > 0 {
                bail!("{failed} line(s) could not be encoded");
            }
        }
        CanCommand::Replay {
            can,
            speed,
            interface,
            log,
        } => {
            use drivetune::can::transport::{LinkSpec, open};
            if !(speed >= 0.0 && speed.is_finite()) {
                bail!("--speed must be a finite number >= 0, got {speed}");
            }
            let mut link = open(&can.parse::<LinkSpec>()?)?;
            let stats = drivetune::can::replay(
                log_or_stdin(&log)?,
                link.as_mut(),
                speed,
                interface.as_deref(),
            )?;
            for (line, why) in &stats.skipped {
                eprintln!("line {line} skipped: {why}");
            }
            writeln!(
                out,
                "{}",
                serde_json::json!({"sent": stats.sent, "skipped": stats.skipped_total, "span_s": stats.span_s})
            )?;
        }
    }
    Ok(())
}

/// A request's signals as the codec takes them.
fn signal_pairs(signals: &std::collections::BTreeMap<String, f64>) -> Vec<(&str, f64)> {
    signals.iter().map(|(k, v)| (k.as_str(), *v)).collect()
}
