//! Live-loop timing under load: the loop runs in real time (20 ms period)
//! against the simulated vehicle node on an in-process bus while a busy thread
//! keeps the other core loaded. Prints p99 period jitter and compute per tick;
//! criterion times the safety layer's work for one period's command frames
//! (the controller step itself is in benches/control.rs).

mod common;

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread;

use criterion::{Criterion, criterion_group, criterion_main};

use drivetune::can::Dbc;
use drivetune::can::transport::in_process_pair;
use drivetune::control::ControllerConfig;
use drivetune::policy::{Envelope, Ranges};
use drivetune::sim::SimVehicleNode;
use drivetune::sim::{Scenario, VehicleParams, Weather, WeatherTable};
use drivetune::vehicle::{Authority, LiveLoop, Pacing, SafetyLayer, SafetyLimits};

fn real_time_trip_under_load(seconds: f64) {
    let sc = Scenario::by_name("left_turn").unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let fx = WeatherTable::shipped().unwrap().get(Weather::Sunny);
    let dbc = Dbc::shipped().unwrap();
    let (car, mut vehicle) = in_process_pair();
    let node = SimVehicleNode::new(dbc.clone(), sc.clone(), fx, vp.clone(), 1);
    let stop = Arc::new(AtomicBool::new(false));
    let busy = {
        let stop = stop.clone();
        thread::spawn(move || {
            let mut x = 0u64;
            while !stop.load(Ordering::Relaxed) {
                x = black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
            }
        })
    };
    // The node runs in real time too: a step every 20 ms of wall clock.
    let node_thread = thread::spawn(move || {
        let mut node = node;
        let start = std::time::Instant::now();
        for k in 1..((seconds / 0.02) as u64 + 100) {
            while let Ok(Some(f)) = drivetune::can::transport::CanTransport::recv(
                &mut vehicle,
                std::time::Duration::from_micros(1),
            ) {
                node.handle(&f);
            }
            let Ok(frames) = node.step(0.02) else { break };
            for f in &frames {
                if drivetune::can::transport::CanTransport::send(&mut vehicle, f).is_err() {
                    return;
                }
            }
            let next = start + std::time::Duration::from_millis(20 * k);
            thread::sleep(next.saturating_duration_since(std::time::Instant::now()));
        }
    });
    let (_tx, rx) = tokio::sync::watch::channel(Ranges::shipped().unwrap().default_matrix());
    let mut live = LiveLoop::new(
        Box::new(car),
        dbc.clone(),
        SafetyLayer::new(
            dbc,
            SafetyLimits::shipped().unwrap(),
            VehicleParams::shipped().unwrap().chassis(),
        ),
        &ControllerConfig::shipped().unwrap(),
        Envelope::shipped().unwrap(),
        sc,
        vp,
        rx,
        1.0,
    )
    .with_pacing(Pacing::RealTime);
    let report = live.run((seconds / 0.02) as u64);
    drop(live);
    stop.store(true, Ordering::Relaxed);
    let _ = busy.join();
    let _ = node_thread.join();
    println!(
        "live loop, real time, other core busy, {} ticks ({:?}): period jitter p99 {:.2} ms, compute p99 {:.2} ms, watchdog {:?}",
        report.ticks,
        report.end,
        report.period_jitter_p99_ms,
        report.compute_p99_ms,
        report.watchdog_periods
    );
}

fn live(c: &mut Criterion) {
    real_time_trip_under_load(if common::measuring() { 10.0 } else { 1.0 });
    let mut s = SafetyLayer::new(
        Dbc::shipped().unwrap(),
        SafetyLimits::shipped().unwrap(),
        VehicleParams::shipped().unwrap().chassis(),
    );
    s.on_status(true, 0.0);
    s.engage().unwrap();
    c.bench_function("safety_layer_commands", |b| {
        b.iter(|| {
            black_box(
                s.commands(0.5, 0.01, 0.0, 0.02, true, Authority::Full)
                    .unwrap(),
            )
        })
    });
}

criterion_group!(benches, live);
criterion_main!(benches);
