//! `drivetune drive` (one headless trip over a CAN link) and `drivetune sim
//! vehicle` (the simulated car as a CAN node).

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};

use drivetune::eval::DriveContext;
use drivetune::policy::ActionMatrix;
use drivetune::sim::Scenario;

use super::parse_weather;

use drivetune::domain::ScenarioKind;

#[derive(Args)]
pub(crate) struct DriveTripArgs {
    /// CAN link: udp:HOST:PORT (a `drivetune sim vehicle` elsewhere) or socketcan:IFACE. Default: --sim.
    #[arg(long)]
    can: Option<String>,
    /// Drive the built-in simulated vehicle over an in-process CAN bus (the default).
    #[arg(long)]
    sim: bool,
    #[arg(long, default_value = "left_turn")]
    scenario: ScenarioKind,
    #[arg(long, default_value = "sunny")]
    weather: String,
    /// The action matrix kp,ki,kd,w_lat,w_heading,w_steer (default: the baseline).
    #[arg(long)]
    matrix: Option<String>,
    /// Pace ticks by the simulator's steps instead of the wall clock (co-simulation).
    #[arg(long)]
    lockstep: bool,
    /// Run the control loop at a real-time priority with memory locked (Linux; as far as the
    /// system allows: the summary says what it got).
    #[arg(long)]
    realtime: bool,
    /// With --sim: the simulated car steps no faster than the wall clock, as on the screen.
    #[arg(long)]
    wall_clock: bool,
    /// A camera frame (PNG or JPEG) the planner reads the road from (visibility, friction).
    /// The simulated car has its own camera; on a link without one the planner keeps its
    /// unknown-road defaults.
    #[arg(long, value_name = "PATH")]
    image: Option<PathBuf>,
    /// Where the candump log goes (default: <data dir>/trips/<scenario>-<unix time>.log).
    #[arg(long)]
    log: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
pub(crate) enum SimCommand {
    /// The simulated vehicle as a CAN node: consumes commands, publishes feedback.
    ///
    /// On demand, standard input takes one command a line: `override brake`,
    /// `override accel`, `override steer` (the driver takes that control) or
    /// `release` (the driver lets go).
    Vehicle {
        /// Where to listen, e.g. udp-listen:127.0.0.1:47000.
        #[arg(long)]
        can: String,
        #[arg(long, default_value = "left_turn")]
        scenario: ScenarioKind,
        #[arg(long, default_value = "sunny")]
        weather: String,
        /// Inject a driver brake-pedal override at this time, s.
        #[arg(long)]
        override_at: Option<f64>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Step no faster than the wall clock (50 Hz), as a real car would.
        #[arg(long)]
        real_time: bool,
        /// Also send a bad-checksum, a stale-counter, a wrong-length and an
        /// unknown-ID frame with every step (fault injection).
        #[arg(long)]
        inject_faults: bool,
    },
    /// One open-loop manoeuvre of the vehicle model alone (assets/sim/manoeuvres.toml),
    /// as JSON: its parameters and the trajectory, for a reference model to be
    /// compared with (scripts/commonroad_compare.py).
    Manoeuvre {
        #[arg(value_enum)]
        kind: drivetune::sim::Manoeuvre,
        /// Rear cornering stiffness set to the front's per unit of load (a
        /// single-track model with one normalised stiffness, as CommonRoad's).
        #[arg(long)]
        equal_axle_stiffness: bool,
    },
}

struct SimNodeFlags {
    override_at: Option<f64>,
    seed: u64,
    real_time: bool,
    inject_faults: bool,
}

fn sim_vehicle(
    link: &str,
    scenario: ScenarioKind,
    weather: &str,
    flags: SimNodeFlags,
) -> Result<()> {
    use drivetune::can::transport::{LinkSpec, open};
    use drivetune::sim::{NodeCommand, NodeRunOptions};
    let spec: LinkSpec = link.parse()?;
    let mut link = open(&spec)?;
    let w = parse_weather(weather)?;
    let mut node = drivetune::sim::SimVehicleNode::new(
        drivetune::can::Dbc::shipped()?,
        Scenario::of(scenario)?,
        drivetune::sim::WeatherTable::shipped()?.get(w),
        drivetune::sim::VehicleParams::shipped()?,
        flags.seed,
    );
    if let Some(t) = flags.override_at {
        node.override_at(t);
    }
    if flags.inject_faults {
        node.inject_faults();
    }
    // Overrides on demand: one command a line on standard input.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            match line.parse::<NodeCommand>() {
                Ok(cmd) => {
                    if tx.send(cmd).is_err() {
                        break;
                    }
                }
                Err(e) => eprintln!("{e}"),
            }
        }
    });
    eprintln!(
        "simulated vehicle on {} ({scenario}, {w}); waiting for a controller",
        link.describe()
    );
    let node = drivetune::sim::run_lockstep(
        node,
        link.as_mut(),
        NodeRunOptions {
            real_time: flags.real_time,
            commands: Some(rx),
            ..NodeRunOptions::default()
        },
    );
    let m =
        drivetune::eval::trip_metrics(&node.trip_log(ActionMatrix::from_fn(|_| f64::NAN), w), None);
    outln!(
        "{}",
        serde_json::json!({"time_s": node.time(), "override_began_s": node.override_began, "metrics": m})
    );
    Ok(())
}

pub(crate) fn drive_trip(args: DriveTripArgs, data_dir: &Path) -> Result<()> {
    use drivetune::can::transport::LinkSpec;
    use drivetune::copilot::{Camera, SimulatedCar, Situation, TripResult, TripRunner, Vehicle};
    let ctx = DriveContext::shipped()?;
    let scenario = Scenario::of(args.scenario)?;
    let w = parse_weather(&args.weather)?;
    let matrix = match &args.matrix {
        Some(m) => {
            ctx.envelope
                .apply(
                    &ctx.envelope.ranges().default_matrix(),
                    &m.parse::<ActionMatrix>()?,
                )
                .matrix
        }
        None => ctx.envelope.ranges().default_matrix(),
    };
    let (_tx, rx) = tokio::sync::watch::channel(matrix);
    let (vehicle, camera) = match (&args.can, args.sim) {
        (Some(spec), false) => (Vehicle::Link(spec.parse::<LinkSpec>()?), Camera::None),
        (Some(_), true) => bail!("give either --sim or --can, not both"),
        // The simulated car has a camera: the planner reads the road from it.
        (None, _) => (
            Vehicle::Simulated(SimulatedCar {
                real_time: args.wall_clock,
                ..SimulatedCar::new(w, 1)
            }),
            Camera::simulated(),
        ),
    };
    let camera = match &args.image {
        Some(p) => Camera::Still(std::sync::Arc::new(drivetune::scene::load_frame(p)?)),
        None => camera,
    };
    let at = Situation::new(Some(scenario.kind), Some(w));
    let road = (!matches!(camera, Camera::None)).then(|| camera.road(&at));
    let mut runner = TripRunner::new(&ctx, &scenario, vehicle, rx)?.with_road(road);
    if args.lockstep {
        runner = runner.lockstep();
    }
    runner = runner.realtime(args.realtime);
    let TripResult { report, node } = runner.run()?;
    let metrics = node.map(|n| drivetune::eval::trip_metrics(&n.trip_log(matrix, w), None));
    let log_path = match &args.log {
        Some(p) => p.clone(),
        None => {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            data_dir
                .join("trips")
                .join(format!("{}-{secs}.log", scenario.kind))
        }
    };
    if let Some(parent) = log_path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::write(&log_path, report.candump.join("\n") + "\n")
        .with_context(|| format!("cannot write {}", log_path.display()))?;
    let summary = serde_json::json!({
        "road": road,
        "end": report.end, "ticks": report.ticks, "takeovers": report.takeovers,
        "watchdog_periods": report.watchdog_periods, "stop_commands": report.stop_commands, "dropped_frames": report.dropped_frames,
        "stop_reason": report.stop_reason, "lost_messages": report.lost_messages,
        "speed_disagreement_periods": report.speed_disagreement_periods,
        "missed_periods": report.missed_periods, "lockstep_timeouts": report.lockstep_timeouts,
        "frames_sent": report.frames_sent, "frames_received": report.frames_received,
        "period_jitter_p99_ms": report.period_jitter_p99_ms, "jitter": report.jitter, "compute_p99_ms": report.compute_p99_ms,
        "realtime": report.realtime.as_ref().map(|r| r.describe()),
        "metrics": metrics, "candump_log": log_path.display().to_string(),
    });
    if args.json {
        outln!("{summary}");
    } else {
        outln!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}

pub(crate) fn sim(cmd: SimCommand) -> Result<()> {
    match cmd {
        SimCommand::Vehicle {
            can,
            scenario,
            weather,
            override_at,
            seed,
            real_time,
            inject_faults,
        } => sim_vehicle(
            &can,
            scenario,
            &weather,
            SimNodeFlags {
                override_at,
                seed,
                real_time,
                inject_faults,
            },
        ),
        SimCommand::Manoeuvre {
            kind,
            equal_axle_stiffness,
        } => {
            let run = drivetune::sim::run_manoeuvre(
                &drivetune::sim::VehicleParams::shipped()?,
                &drivetune::sim::Manoeuvres::shipped()?,
                kind,
                equal_axle_stiffness,
            );
            println!("{}", serde_json::to_string(&run)?);
            Ok(())
        }
    }
}
