//! The live loop over a CAN link with the simulated vehicle node on the other
//! end (in-process bus, node in its own thread, lock-step co-simulation: the
//! host's scheduling stalls of 60-80 ms would otherwise trip the 60 ms watchdog).

mod common;

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::thread;
use std::time::Duration;

use drivetune::can::transport::in_process_pair;
use drivetune::can::{Dbc, FrameCheck, RxChecker};
use drivetune::control::ControllerConfig;
use drivetune::domain::ScenarioKind;
use drivetune::policy::{Envelope, Ranges};
use drivetune::sim::{
    NodeCommand, NodeRunOptions, OverrideKind, Sample, Scenario, SimVehicleNode, TripSetup,
    VehicleParams, Weather, WeatherTable, run_lockstep, run_trip,
};
use drivetune::vehicle::{
    Authority, LiveLoop, LiveReport, LoopEnd, Pacing, SafetyLayer, SafetyLimits, TakeoverKind,
    Yields,
};

// Lock-step co-simulation paces the loop; the wall period only matters in real time.
const SPEEDUP: f64 = 1.0;

struct NodeRun {
    max_lateral_error: f64,
    time: f64,
    engaged_at_end: bool,
    samples: Vec<Sample>,
}

/// What a test does to the simulated car before and during the trip.
#[derive(Default)]
struct Faults {
    override_at: Option<f64>,
    silent_after: Option<f64>,
    frozen_counters_at: Option<f64>,
    speed_bias: Option<(f64, f64)>,
    silence: Option<(f64, &'static str)>,
    /// The driver presses this from the first time, lets go at the second.
    press: Option<(OverrideKind, f64, Option<f64>)>,
    /// The driver is already pressing this when the trip is to begin.
    pressed_at_engagement: Option<OverrideKind>,
}

/// The same trip in-process (baseline matrix, sunny, seed 42), for comparison.
fn in_process(scenario: &str) -> drivetune::eval::TripMetrics {
    let sc = Scenario::by_name(scenario).unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let cfg = ControllerConfig::shipped().unwrap();
    let log = run_trip(&TripSetup {
        road: drivetune::scene::SceneDescription::from_weather(Weather::Sunny).road(),
        scenario: &sc,
        weather: Weather::Sunny,
        effects: WeatherTable::shipped().unwrap().get(Weather::Sunny),
        matrix: Ranges::shipped().unwrap().default_matrix(),
        vehicle: &vp,
        controller: &cfg,
        seed: 42,
        steering: Some(SafetyLimits::shipped().unwrap().steering(&vp.chassis())),
    });
    drivetune::eval::trip_metrics(&log, None)
}

fn drive(scenario: &str, faults: Faults) -> (LiveReport, NodeRun) {
    let sc = Scenario::by_name(scenario).unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let weather = WeatherTable::shipped().unwrap().get(Weather::Sunny);
    let dbc = Dbc::shipped().unwrap();
    let (car_end, node_end) = in_process_pair();
    let mut node = SimVehicleNode::new(dbc.clone(), sc.clone(), weather, vp.clone(), 42);
    if let Some(t) = faults.override_at {
        node.override_at(t);
    }
    if let Some(t) = faults.frozen_counters_at {
        node.freeze_counters_at(t);
    }
    if let Some((t, bias)) = faults.speed_bias {
        node.bias_speed_from(t, bias);
    }
    if let Some((t, name)) = faults.silence {
        node.silence_from(t, name);
    }
    if let Some(kind) = faults.pressed_at_engagement {
        node.press(kind);
    }
    let observer = faults.press.map(|(kind, from, until)| {
        let mut state = 0;
        Box::new(move |s: &Sample| match state {
            0 if s.t >= from => {
                state = 1;
                Some(NodeCommand::Override(kind))
            }
            1 if until.is_some_and(|u| s.t >= u) => {
                state = 2;
                Some(NodeCommand::Release)
            }
            _ => None,
        }) as Box<dyn FnMut(&Sample) -> Option<NodeCommand> + Send>
    });
    let silent_after = faults.silent_after;
    let node_thread = thread::spawn(move || {
        let mut link = node_end;
        let node = run_lockstep(
            node,
            &mut link,
            NodeRunOptions {
                silent_after,
                observer,
                ..NodeRunOptions::default()
            },
        );
        NodeRun {
            max_lateral_error: node.max_lateral_error,
            time: node.time(),
            engaged_at_end: node.engaged(),
            samples: node.samples.clone(),
        }
    });
    let (_tx, rx) = tokio::sync::watch::channel(Ranges::shipped().unwrap().default_matrix());
    let safety = SafetyLayer::new(
        dbc.clone(),
        SafetyLimits::shipped().unwrap(),
        VehicleParams::shipped().unwrap().chassis(),
    );
    let live = LiveLoop::new(
        Box::new(car_end),
        dbc,
        safety,
        &ControllerConfig::shipped().unwrap(),
        Envelope::shipped().unwrap(),
        sc,
        vp,
        rx,
        SPEEDUP,
    );
    // A tick without the node's step counts as a silent period; the wait is
    // long enough that a loaded host's stall (CI's 2 cores, the other
    // tests' threads beside these two) does not pass for one.
    let mut live = live.with_pacing(Pacing::Lockstep {
        timeout: Duration::from_millis(500),
    });
    let report = live.run(3000);
    drop(live);
    (report, node_thread.join().unwrap())
}

/// How long the trip ran, from the vehicle's confirmed engagement to the
/// loop's last tick, s.
fn trip_seconds(report: &LiveReport) -> f64 {
    let began = report.trip_began_tick.expect("the trip began");
    (report.ticks - began) as f64 * 0.02
}

/// One test, run one flow after another (each flow has two threads).
#[test]
fn live_loop_flows() {
    left_turn_over_can_matches_the_in_process_simulation();
    driver_override_disengages_within_one_tick_and_is_recorded();
    lost_feedback_stops_the_car_within_three_periods();
    a_stuck_counter_revokes_control_with_a_controlled_stop();
    the_accelerator_takes_the_pedals_and_leaves_us_the_steering();
    steering_torque_ends_everything();
    a_lost_message_stops_the_car_after_its_timeout();
    disagreeing_speed_sources_stop_the_car();
    a_vehicle_that_refuses_the_engagement_is_never_commanded();
}

/// The node refuses to engage while the driver brakes (as a real DBW
/// system does): the loop asks, waits the ready wait (5 s), and ends as
/// "never ready" without one command frame on the bus.
fn a_vehicle_that_refuses_the_engagement_is_never_commanded() {
    let (report, node) = drive(
        "left_turn",
        Faults {
            pressed_at_engagement: Some(OverrideKind::Brake),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::NeverReady, "{report:?}");
    assert_eq!(report.trip_began_tick, None);
    assert!(report.takeovers.is_empty(), "{:?}", report.takeovers);
    // 5 s of 20 ms periods, then the end.
    assert!((250..=252).contains(&report.ticks), "{}", report.ticks);
    // The trip's log (both directions): engage requests, no command.
    let dbc = Dbc::shipped().unwrap();
    let logged: Vec<String> = report
        .candump
        .iter()
        .filter_map(|l| drivetune::can::parse_line(l).ok())
        .filter_map(|l| dbc.decode(&l.frame).ok().map(|(m, _)| m.name.clone()))
        .collect();
    assert!(
        logged.iter().any(|m| m == "DBW_ENABLE"),
        "the engagement was asked for"
    );
    for command in ["ACCEL_CMD", "BRAKE_CMD", "STEER_CMD"] {
        assert!(!logged.iter().any(|m| m == command), "{command} went out");
    }
    assert!(!node.engaged_at_end);
    assert_eq!(node.time, 0.0, "the car never drove");
}

fn the_accelerator_takes_the_pedals_and_leaves_us_the_steering() {
    // Pressed through the first lane change (1.1-4.7 s at 50 km/h).
    let (report, node) = drive(
        "lane_change",
        Faults {
            press: Some((OverrideKind::Accel, 1.5, Some(3.5))),
            ..Faults::default()
        },
    );
    assert_eq!(
        report.end,
        LoopEnd::RouteDone,
        "the trip goes on: {report:?}"
    );
    assert_eq!(report.takeovers.len(), 1, "{:?}", report.takeovers);
    let t = &report.takeovers[0];
    assert_eq!(
        (t.kind, t.yields),
        (TakeoverKind::Accelerator, Yields::Longitudinal)
    );
    assert!((t.time_s - 1.5).abs() <= 0.06, "{}", t.time_s);
    // While pressed the car follows the driver's foot (+1 m/s^2), and our
    // steering goes on changing lanes.
    let held: Vec<&Sample> = node
        .samples
        .iter()
        .filter(|s| s.t > 1.6 && s.t < 3.5)
        .collect();
    assert!(
        held.iter().all(|s| (s.accel_cmd - 1.0).abs() < 1e-9),
        "the pedal is the driver's"
    );
    let steer_span = held.iter().map(|s| s.steer_cmd).fold(f64::MIN, f64::max)
        - held.iter().map(|s| s.steer_cmd).fold(f64::MAX, f64::min);
    assert!(steer_span > 0.01, "steering still ours: {steer_span}");
    // Let go at 3.5 s: a period with nothing from either, then ours again,
    // ramping from zero at the rate limit (10 m/s^3, 0.2 m/s^2 a period).
    let i0 = node
        .samples
        .iter()
        .position(|s| s.t > 3.5 && s.accel_cmd != 1.0)
        .unwrap();
    for j in 0..4 {
        let a = node.samples[i0 + j].accel_cmd;
        assert!(a.abs() <= 0.2 * j as f64 + 1e-3, "{j} periods after: {a}");
    }
    assert!(node.max_lateral_error < 1.0, "{}", node.max_lateral_error);
}

fn steering_torque_ends_everything() {
    let (report, node) = drive(
        "lane_change",
        Faults {
            press: Some((OverrideKind::Steer, 2.0, None)),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::Takeover, "{report:?}");
    let t = &report.takeovers[0];
    assert_eq!((t.kind, t.yields), (TakeoverKind::Steering, Yields::All));
    assert!(!node.engaged_at_end);
}

fn a_lost_message_stops_the_car_after_its_timeout() {
    let (report, _node) = drive(
        "lane_change",
        Faults {
            silence: Some((3.0, "INS_POSITION")),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::IntegrityStop, "{report:?}");
    assert_eq!(report.lost_messages, ["INS_POSITION"]);
    // 10 periods of 20 ms, floored at 0.2 s (assets/vehicle/safety.toml):
    // the stop comes 0.2 s after the last frame.
    let stopped_at = trip_seconds(&report);
    assert!((stopped_at - 3.2).abs() < 0.03, "{stopped_at}");
    assert!(report.stop_commands > 0);
    assert!(
        report
            .stop_reason
            .as_deref()
            .unwrap_or("")
            .contains("INS_POSITION")
    );
}

fn disagreeing_speed_sources_stop_the_car() {
    let (report, _node) = drive(
        "acceleration",
        Faults {
            speed_bias: Some((3.0, 3.0)),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::IntegrityStop, "{report:?}");
    assert!(
        report
            .stop_reason
            .as_deref()
            .unwrap_or("")
            .contains("disagree"),
        "{report:?}"
    );
    // Five periods in a row after 3 s.
    let stopped_at = trip_seconds(&report);
    assert!((stopped_at - 3.1).abs() < 0.03, "{stopped_at}");
    assert_eq!(report.speed_disagreement_periods, 5);
    // Without the bias the sensor's noise never counts as disagreement.
    let (clean, _) = drive("acceleration", Faults::default());
    assert_eq!(clean.end, LoopEnd::RouteDone);
    assert_eq!(clean.speed_disagreement_periods, 0);
}

fn a_stuck_counter_revokes_control_with_a_controlled_stop() {
    let (report, _node) = drive(
        "acceleration",
        Faults {
            frozen_counters_at: Some(3.0),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::IntegrityStop, "{report:?}");
    // Five wrong counters on one message take five periods after 3 s, the
    // stop the period after.
    let stopped_at = trip_seconds(&report);
    assert!((stopped_at - 3.12).abs() < 0.03, "{stopped_at}");
    assert!(report.stop_commands > 0, "the stop is commanded");
    assert!(
        report
            .dropped_frames
            .get("StaleCounter")
            .copied()
            .unwrap_or(0)
            >= 5
    );
}

fn left_turn_over_can_matches_the_in_process_simulation() {
    let (report, node) = drive("left_turn", Faults::default());
    assert_eq!(report.end, LoopEnd::RouteDone, "{report:?}");
    assert!(
        report.dropped_frames.is_empty(),
        "{:?}",
        report.dropped_frames
    );
    let reference = in_process("left_turn");
    eprintln!(
        "over CAN: lateral error {:.3} m, time {:.2} s; in-process: {:.3} m, {:.2} s; jitter p99 {:.3} ms, compute p99 {:.3} ms, lock-step timeouts {}",
        node.max_lateral_error,
        node.time,
        reference.max_lateral_error,
        reference.trip_time,
        report.period_jitter_p99_ms,
        report.compute_p99_ms,
        report.lockstep_timeouts
    );
    // Same physics and controller, a CAN link in between (one period of
    // latency, signal quantisation, noise on the INS pose instead of on the
    // errors): within a few percent.
    assert!((node.time - reference.trip_time).abs() / reference.trip_time < 0.02);
    let rel =
        (node.max_lateral_error - reference.max_lateral_error).abs() / reference.max_lateral_error;
    assert!(rel < 0.10, "lateral error differs by {:.1} %", rel * 100.0);
}

fn driver_override_disengages_within_one_tick_and_is_recorded() {
    let (report, node) = drive(
        "left_turn",
        Faults {
            override_at: Some(4.0),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::Takeover, "{report:?}");
    let t = &report.takeovers[0];
    assert_eq!(t.reason, "driver brake pedal");
    assert_eq!((t.kind, t.yields), (TakeoverKind::Brake, Yields::All));
    // The loop disengages in the tick the override frame arrives: within a
    // period or two of the pedal press (the two ends keep their own clocks).
    assert!((t.time_s - 4.0).abs() <= 0.06, "{}", t.time_s);
    assert!(!node.engaged_at_end);
    assert!(
        report.candump.iter().any(|l| l.contains(" 100#")),
        "the disengage frame is in the candump log"
    );
}

fn lost_feedback_stops_the_car_within_three_periods() {
    let (report, _node) = drive(
        "acceleration",
        Faults {
            silent_after: Some(3.0),
            ..Faults::default()
        },
    );
    assert_eq!(report.end, LoopEnd::WatchdogStop, "{report:?}");
    assert!(
        report.watchdog_periods.unwrap() <= 3,
        "{:?}",
        report.watchdog_periods
    );
}

/// `drivetune sim vehicle` in its own process on an ephemeral UDP port; its
/// first line on standard error names the address.
fn spawn_sim(data: &Path, scenario: &str, extra: &[&str]) -> (Child, String) {
    spawn_sim_as(
        Command::new(env!("CARGO_BIN_EXE_drivetune")),
        data,
        scenario,
        extra,
    )
}

/// The simulated car as `spawn_sim`, started through `sim` (the binary
/// itself, or a launcher in front of it).
fn spawn_sim_as(mut sim: Command, data: &Path, scenario: &str, extra: &[&str]) -> (Child, String) {
    let mut sim = sim
        .args(["--data-dir"])
        .arg(data)
        .args([
            "sim",
            "vehicle",
            "--can",
            "udp-listen:127.0.0.1:0",
            "--scenario",
            scenario,
            "--seed",
            "42",
        ])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(sim.stderr.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let addr = first
        .split("udp-listen:")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    (sim, addr)
}

/// `drivetune drive` against a simulator at `addr`, lock-step, in the background.
fn spawn_drive(data: &Path, addr: &str, scenario: &str, log: &Path) -> Child {
    spawn_drive_paced(data, addr, scenario, log, "--lockstep")
}

/// `spawn_drive` with the pacing flag given (`--lockstep`, `--realtime`).
fn spawn_drive_paced(data: &Path, addr: &str, scenario: &str, log: &Path, pacing: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .args(["--data-dir"])
        .arg(data)
        .args([
            "drive",
            "--can",
            &format!("udp:{addr}"),
            "--scenario",
            scenario,
            pacing,
            "--json",
            "--log",
        ])
        .arg(log)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn json_of(child: Child) -> serde_json::Value {
    let out = child.wait_with_output().unwrap();
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

#[test]
fn a_trip_over_udp_with_the_simulator_in_another_process_matches_in_process() {
    let data = tempfile::tempdir().unwrap();
    for kind in ScenarioKind::ALL {
        let scenario = kind.name();
        let (sim, addr) = spawn_sim(data.path(), scenario, &[]);
        let log = data.path().join(format!("{scenario}.log"));
        let report = json_of(spawn_drive(data.path(), &addr, scenario, &log));
        assert_eq!(report["end"], "route_done", "{scenario}: {report}");
        let sim_json = json_of(sim);
        let over_udp = &sim_json["metrics"];
        // The same trip in-process.
        let m = in_process(scenario);
        // Relative tolerance, with an absolute floor for values near zero
        // (a 1 cm lateral error on a straight road is sensor noise).
        let close = |name: &str, ours: f64, rel: f64, floor: f64| {
            let theirs = over_udp[name].as_f64().unwrap();
            eprintln!("{scenario} {name}: udp {theirs:.4} in-process {ours:.4}");
            assert!(
                (theirs - ours).abs() <= (rel * ours.abs()).max(floor),
                "{scenario} {name}: {theirs} vs {ours}"
            );
        };
        close("trip_time", m.trip_time, 0.02, 0.0);
        close("max_lateral_error", m.max_lateral_error, 0.10, 0.02);
        close("sv_x", m.sv_x, 0.05, 0.01);
        // The two trips see different sensor-noise draws; in the lane change
        // |ay| moved 0.454–0.469 over UDP between runs against 0.481 in-process.
        close("mean_abs_ay", m.mean_abs_ay, 0.08, 0.02);
        if let Some(ttc) = m.min_ttc {
            close("min_ttc", ttc, 0.05, 0.0);
        }
        assert!(
            std::fs::metadata(&log).unwrap().len() > 1000,
            "candump log written"
        );
    }
}

#[test]
fn killing_the_simulator_process_mid_trip_stops_the_car_within_three_periods() {
    // Wall-clock timing: not beside the loaded test's busy processes.
    let _cores = common::take_the_cores();
    let data = tempfile::tempdir().unwrap();
    // The simulator keeps wall-clock time, so the trip is still under way
    // when it dies.
    let (mut sim, addr) = spawn_sim(data.path(), "acceleration", &["--real-time"]);
    let log = data.path().join("killed.log");
    let drive = spawn_drive(data.path(), &addr, "acceleration", &log);
    thread::sleep(Duration::from_millis(1500));
    sim.kill().unwrap(); // SIGKILL: no goodbye frame
    sim.wait().unwrap();
    let report = json_of(drive);
    assert_eq!(report["end"], "watchdog_stop", "{report}");
    let periods = report["watchdog_periods"].as_u64().unwrap();
    assert!(periods <= 3, "{report}");
    // After it, the loop ramps the command down to a firm, bounded stop and
    // holds it, steering held: the last command in the trip's log brakes.
    assert!(report["stop_commands"].as_u64().unwrap() > 10, "{report}");
    let dbc = Dbc::shipped().unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    let last = |message: &str, signal: &str| {
        text.lines()
            .rev()
            .filter_map(|l| drivetune::can::parse_line(l).ok())
            .find_map(|l| match dbc.decode(&l.frame) {
                Ok((m, v)) if m.name == message => Some(v[signal]),
                _ => None,
            })
            .unwrap()
    };
    assert_eq!(last("ACCEL_CMD", "ACCEL_CMD"), 0.0);
    let decel = last("BRAKE_CMD", "BRAKE_DECEL_CMD");
    assert!((decel - 2.5).abs() < 0.05, "stop deceleration {decel}");
}

#[test]
fn an_override_asked_for_on_demand_disengages_within_one_tick() {
    // Wall-clock timing: not beside the loaded test's busy processes.
    let _cores = common::take_the_cores();
    let data = tempfile::tempdir().unwrap();
    let (mut sim, addr) = spawn_sim(data.path(), "left_turn", &["--real-time"]);
    let log = data.path().join("override.log");
    let drive = spawn_drive(data.path(), &addr, "left_turn", &log);
    thread::sleep(Duration::from_millis(1500));
    // The safety driver grabs the wheel.
    writeln!(sim.stdin.take().unwrap(), "override steer").unwrap();
    let report = json_of(drive);
    assert_eq!(report["end"], "takeover", "{report}");
    let takeover = &report["takeovers"][0];
    assert_eq!(takeover["reason"], "driver steering", "{report}");
    assert_eq!(
        (&takeover["kind"], &takeover["yields"]),
        (&serde_json::json!("steering"), &serde_json::json!("all")),
        "{report}"
    );
    let sim_json = json_of(sim);
    let began = sim_json["override_began_s"].as_f64().unwrap();
    let seen = takeover["time_s"].as_f64().unwrap();
    // Within one tick of the node's step that reported it (the ends keep their own clocks).
    assert!(began > 0.5, "the override came mid-trip: {began}");
    assert!(
        (seen - began).abs() <= 0.06,
        "override at {began} s, takeover at {seen} s"
    );
}

/// The override matrix's third row over UDP: the accelerator, pressed and
/// let go on the simulator's standard input, takes the pedals only; the
/// trip goes on to the end of the route.
#[test]
fn the_accelerator_over_udp_is_a_longitudinal_takeover_and_the_trip_goes_on() {
    // Wall-clock timing: not beside the loaded test's busy processes.
    let _cores = common::take_the_cores();
    let data = tempfile::tempdir().unwrap();
    let (mut sim, addr) = spawn_sim(data.path(), "left_turn", &["--real-time"]);
    let log = data.path().join("accel.log");
    let drive = spawn_drive(data.path(), &addr, "left_turn", &log);
    let mut stdin = sim.stdin.take().unwrap();
    thread::sleep(Duration::from_millis(1500));
    writeln!(stdin, "override accel").unwrap();
    thread::sleep(Duration::from_millis(1000));
    writeln!(stdin, "release").unwrap();
    let report = json_of(drive);
    assert_eq!(report["end"], "route_done", "{report}");
    let takeovers = report["takeovers"].as_array().unwrap();
    assert_eq!(takeovers.len(), 1, "{report}");
    assert_eq!(takeovers[0]["kind"], "accelerator", "{report}");
    assert_eq!(takeovers[0]["yields"], "longitudinal", "{report}");
    drop(stdin);
    let sim_json = json_of(sim);
    assert!(
        sim_json["override_began_s"].as_f64().unwrap() > 0.5,
        "{sim_json}"
    );
}

/// Both trips reached the end of the route, and each metric (name, rel,
/// floor) agrees within `rel` of the first trip's, or `floor` near zero.
fn assert_same_trip(
    reports: [&serde_json::Value; 2],
    metrics: [(&str, &serde_json::Value); 2],
    tolerances: &[(&str, f64, f64)],
) {
    for report in reports {
        assert_eq!(report["end"], "route_done", "{report}");
    }
    let [(a_name, a), (b_name, b)] = metrics;
    for &(name, rel, floor) in tolerances {
        let (x, y) = (a[name].as_f64().unwrap(), b[name].as_f64().unwrap());
        eprintln!("{name}: {a_name} {x:.4}, {b_name} {y:.4}");
        assert!(
            (x - y).abs() <= (rel * x.abs()).max(floor),
            "{name}: {a_name} {x}, {b_name} {y}"
        );
    }
}

/// Processes that keep every core busy until dropped (the load an on-board
/// language model puts on the car's computer, at its worst). Each also ends
/// when the test process is gone: a killed test run (no Drop) once left two
/// of them spinning, and the next run's language-model tests timed out.
struct BusyCores(Vec<Child>);

impl BusyCores {
    fn start(n: usize) -> BusyCores {
        BusyCores(
            (0..n)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while kill -0 $PPID 2>/dev/null; do :; done"])
                        .spawn()
                        .unwrap()
                })
                .collect(),
        )
    }
}

impl Drop for BusyCores {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Issue 19's case, as on the screen: the simulated car on the wall clock,
/// the night lane change with an aggressive matrix, both cores kept busy by
/// two other processes. Before the lock-step fix a loaded host left the
/// commands periods behind the car (braking at -5 m/s^2, 1.9 m off the
/// lane); now the loaded trip drives as the unloaded, flat-out one.
#[test]
fn a_wall_clock_trip_with_both_cores_busy_drives_as_the_unloaded_one() {
    let _cores = common::take_the_cores();
    let data = tempfile::tempdir().unwrap();
    let drive = |wall_clock: bool| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_drivetune"));
        cmd.arg("--data-dir").arg(data.path()).args([
            "drive",
            "--sim",
            "--scenario",
            "lane_change",
            "--weather",
            "night",
            "--matrix",
            "1.55,0.21,0.129,1.68,0.315,0.385",
            "--json",
            "--log",
        ]);
        cmd.arg(data.path().join(format!("wall-{wall_clock}.log")));
        if wall_clock {
            cmd.arg("--wall-clock");
        }
        json_of(
            cmd.stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        )
    };
    let unloaded = drive(false);
    let loaded = {
        let _load = BusyCores::start(2);
        drive(true)
    };
    eprintln!("unloaded: {unloaded}\nloaded: {loaded}");
    // Lock-step under load is the same trip; a tick that waited past the
    // lock-step timeout (500 ms) would change a rate limit, hence the slack.
    assert_same_trip(
        [&unloaded, &loaded],
        [
            ("unloaded", &unloaded["metrics"]),
            ("loaded", &loaded["metrics"]),
        ],
        &[
            ("trip_time", 0.01, 0.0),
            ("max_lateral_error", 0.05, 0.01),
            ("mean_abs_ax", 0.05, 0.01),
            ("mean_abs_ay", 0.05, 0.01),
        ],
    );
    assert!(
        loaded["metrics"]["max_lateral_error"].as_f64().unwrap() < 0.5,
        "the car stays in its lane: {loaded}"
    );
}

#[test]
fn bad_frames_are_dropped_and_counted_while_the_trip_goes_on() {
    let data = tempfile::tempdir().unwrap();
    let (sim, addr) = spawn_sim(data.path(), "left_turn", &["--inject-faults"]);
    let log = data.path().join("faults.log");
    let report = json_of(spawn_drive(data.path(), &addr, "left_turn", &log));
    assert_eq!(report["end"], "route_done", "{report}");
    let dropped = &report["dropped_frames"];
    let ticks = report["ticks"].as_u64().unwrap();
    for kind in ["BadChecksum", "StaleCounter", "WrongLength", "UnknownId"] {
        let n = dropped[kind].as_u64().unwrap_or(0);
        // One of each per simulator step: about one per tick.
        assert!(
            n + 10 >= ticks,
            "{kind}: {n} dropped over {ticks} ticks: {report}"
        );
    }
    let m = in_process("left_turn");
    let sim_json = json_of(sim);
    let t = sim_json["metrics"]["trip_time"].as_f64().unwrap();
    assert!(
        (t - m.trip_time).abs() / m.trip_time < 0.02,
        "{t} vs {}",
        m.trip_time
    );
}

#[test]
fn follows_commands_only_when_engaged_and_reports_overrides() {
    let dbc = Dbc::shipped().unwrap();
    let sc = Scenario::by_name("acceleration").unwrap();
    let fx = WeatherTable::shipped().unwrap().get(Weather::Sunny);
    let mut node = SimVehicleNode::new(dbc.clone(), sc, fx, VehicleParams::shipped().unwrap(), 1);
    node.override_at(3.0);
    let mut safety = SafetyLayer::new(
        dbc.clone(),
        SafetyLimits::shipped().unwrap(),
        VehicleParams::shipped().unwrap().chassis(),
    );
    let mut rx = RxChecker::new(dbc.clone());
    // Not engaged: commands are ignored, the car stays put.
    safety.on_status(true, 0.0);
    for _ in 0..50 {
        for f in node.step(0.02).unwrap() {
            assert!(
                matches!(rx.check(&f), FrameCheck::Accepted(_)),
                "feedback frames verify"
            );
        }
    }
    assert_eq!(node.state().vx, 0.0);
    node.handle(&safety.engage().unwrap());
    assert!(node.engaged());
    for _ in 0..100 {
        for f in safety
            .commands(1.5, 0.0, 0.0, 0.02, true, Authority::Full)
            .unwrap()
        {
            node.handle(&f);
        }
        node.step(0.02).unwrap();
    }
    assert!(node.state().vx > 1.5, "{}", node.state().vx);
    // At 3 s the driver brakes: the node disengages and says why.
    let mut saw_override = false;
    for _ in 0..10 {
        for f in node.step(0.02).unwrap() {
            if let FrameCheck::Accepted(v) = rx.check(&f) {
                saw_override |= v.get("OVERRIDE_BRAKE").copied().unwrap_or(0.0) > 0.5;
            }
        }
    }
    assert!(saw_override && !node.engaged());
}

/// The on-board language model deciding in another process, over and over,
/// until dropped: llama.cpp's threads on both cores, as when a passenger
/// speaks mid-trip. Counts the decisions the model itself made or tried
/// (prefill ran), fallbacks included: the load is what matters here.
struct LanguageModelDeciding {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    worker: Option<thread::JoinHandle<usize>>,
}

impl LanguageModelDeciding {
    fn start(data: &Path) -> LanguageModelDeciding {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (flag, data) = (stop.clone(), data.to_path_buf());
        let worker = thread::spawn(move || {
            let mut decided = 0;
            while !flag.load(Ordering::Relaxed) {
                let answer = common::json_output(
                    Command::new(env!("CARGO_BIN_EXE_drivetune"))
                        .arg("--data-dir")
                        .arg(&data)
                        .args(["ask", "My knee hurts, go easy", "--scenario", "lane_change"])
                        .args(["--model", "llm", "--json"]),
                );
                if answer["stages_ms"]["prefill_ms"].as_f64().unwrap_or(0.0) > 0.0 {
                    decided += 1;
                }
            }
            decided
        });
        LanguageModelDeciding {
            stop,
            worker: Some(worker),
        }
    }

    /// Stops the load; how many decisions ran the model.
    fn finish(mut self) -> usize {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.worker.take().map_or(0, |w| w.join().unwrap())
    }
}

impl Drop for LanguageModelDeciding {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Issue 19's last case: the loop's real-time mode (its own wall-clock
/// pacing at SCHED_FIFO, memory locked), the simulated car on its own wall
/// clock in another process, over UDP, while the language model decides
/// beside them. The simulated car stands for the car's own computers, which
/// never share ours: where the system allows, it runs at a real-time
/// priority too, so the load starves neither end. The trip must then end as
/// the lock-step one does, within the UDP comparison's tolerances (the two
/// ends keep their own clocks, so samples fall at other instants), with the
/// missed periods counted and rare. Where the system refuses real-time
/// priority, a starved loop may instead end in the watchdog's controlled
/// stop (its degraded mode): then the test checks that stop.
#[test]
fn a_real_time_trip_over_udp_while_the_language_model_decides_matches_lock_step() {
    let _cores = common::take_the_cores();
    let cfg = drivetune::llm::LlmConfig::shipped().unwrap();
    if common::fetched_model(&cfg.model, "smollm2").is_none() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let scenario = "lane_change";
    let (sim, addr) = spawn_sim(data.path(), scenario, &[]);
    let lockstep = json_of(spawn_drive(
        data.path(),
        &addr,
        scenario,
        &data.path().join("lockstep.log"),
    ));
    let lockstep_sim = json_of(sim);
    let load = LanguageModelDeciding::start(data.path());
    let chrt_works = Command::new("chrt")
        .args(["-f", "40", "true"])
        .status()
        .is_ok_and(|s| s.success());
    let node = if chrt_works {
        let mut c = Command::new("chrt");
        c.args(["-f", "40", env!("CARGO_BIN_EXE_drivetune")]);
        c
    } else {
        Command::new(env!("CARGO_BIN_EXE_drivetune"))
    };
    let (sim, addr) = spawn_sim_as(node, data.path(), scenario, &["--real-time"]);
    let realtime = json_of(spawn_drive_paced(
        data.path(),
        &addr,
        scenario,
        &data.path().join("realtime.log"),
        "--realtime",
    ));
    let realtime_sim = json_of(sim);
    let decisions = load.finish();
    eprintln!(
        "lock-step: {lockstep}\n{lockstep_sim}\nreal time, {decisions} model decisions beside: {realtime}\n{realtime_sim}"
    );
    assert!(decisions >= 1, "the language model ran during the trip");
    let granted = realtime["realtime"]
        .as_str()
        .is_some_and(|r| r.contains("SCHED_FIFO"));
    if !(granted && chrt_works) && realtime["end"] == "watchdog_stop" {
        eprintln!("real-time priority refused: the degraded mode's stop");
        assert!(
            realtime["stop_commands"].as_u64().unwrap() > 10,
            "{realtime}"
        );
        assert!(
            realtime["watchdog_periods"].as_u64().is_some(),
            "{realtime}"
        );
        return;
    }
    // The tolerances of the UDP-vs-in-process comparison above: the two
    // ends keep their own clocks here too.
    assert_same_trip(
        [&lockstep, &realtime],
        [
            ("lock-step", &lockstep_sim["metrics"]),
            ("real time", &realtime_sim["metrics"]),
        ],
        &[
            ("trip_time", 0.02, 0.0),
            ("max_lateral_error", 0.10, 0.02),
            ("mean_abs_ax", 0.10, 0.02),
            ("mean_abs_ay", 0.08, 0.02),
            ("min_ttc", 0.05, 0.0),
        ],
    );
    // The loop keeps its period: a missed period is counted, never silent,
    // and rare. Measured here with a cargo build beside the model as well:
    // both ends real-time, 0 missed, period error p99 8.0 ms, the metrics
    // equal to the lock-step trip's; both plain, 8 of 1 164 missed (a
    // 116 ms stall) with the same metrics, or the watchdog's stop.
    let missed = realtime["missed_periods"].as_u64().unwrap();
    let ticks = realtime["ticks"].as_u64().unwrap();
    assert!(
        missed * 50 <= ticks,
        "missed periods under load: {realtime}"
    );
}
