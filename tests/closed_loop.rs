//! Whole-flow tests of the closed loop: controllers on the simulated car in
//! the paper's scenarios.

use drivetune::control::ControllerConfig;
use drivetune::domain::ScenarioKind;
use drivetune::eval::{DriveContext, DriveOptions, FixedPolicy, Metric, run_drive, trip_metrics};
use drivetune::policy::{ActionMatrix, Ranges, Style};
use drivetune::sim::{
    Scenario, TripEnd, TripLog, TripSetup, VehicleParams, Weather, WeatherTable, run_trip,
};

fn drive(name: &str, weather: Weather, m: ActionMatrix) -> (Scenario, TripLog) {
    let sc = Scenario::by_name(name).unwrap();
    let cfg = ControllerConfig::shipped().unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let table = WeatherTable::shipped().unwrap();
    let log = run_trip(&TripSetup {
        road: drivetune::scene::SceneDescription::from_weather(weather).road(),
        scenario: &sc,
        weather,
        effects: table.get(weather),
        matrix: m,
        vehicle: &vp,
        controller: &cfg,
        seed: 42,
        steering: Some(steering(&vp)),
    });
    (sc, log)
}

/// The safety layer's steering bounds, as the car over CAN has them.
fn steering(vp: &VehicleParams) -> drivetune::control::SteeringLimits {
    drivetune::vehicle::SafetyLimits::shipped()
        .unwrap()
        .steering(&vp.chassis())
}

fn baseline() -> ActionMatrix {
    Ranges::shipped().unwrap().default_matrix()
}

#[test]
fn mpc_holds_the_curve_at_30_kmh() {
    let (_, log) = drive("left_turn", Weather::Sunny, baseline());
    assert_eq!(log.end, TripEnd::Completed);
    // Steady part of the quarter circle: from 1/3 to 2/3 of the arc (30 m straight + 37.5 m arc).
    let arc = 23.89 * std::f64::consts::FRAC_PI_2;
    let steady: Vec<f64> = log
        .samples
        .iter()
        .filter(|s| s.s > 30.0 + arc / 3.0 && s.s < 30.0 + 2.0 * arc / 3.0)
        .map(|s| s.e_y.abs())
        .collect();
    assert!(steady.len() > 50);
    let worst = steady.iter().cloned().fold(0.0, f64::max);
    eprintln!("steady lateral error in the curve: {worst:.3} m");
    assert!(worst < 0.2, "steady lateral error {worst:.3} m");
    // Speed stays at 30 km/h through the curve.
    let speeds: Vec<f64> = log.samples.iter().map(|s| s.vx).collect();
    assert!(speeds.iter().all(|v| (v - 30.0 / 3.6).abs() < 0.5));
    // Lateral acceleration reaches v²/R = 2.9 m/s² in the curve.
    let ay_max = log.samples.iter().map(|s| s.ay).fold(0.0, f64::max);
    assert!(ay_max > 2.6 && ay_max < 3.6, "{ay_max}");
}

/// 30 km/h in the 23.89 m curve needs 2.9 m/s^2, most of what snow gives
/// (0.35 g = 3.4 m/s^2): the planner slows for the curve before it and keeps the
/// tyres inside the grip share it is configured for, so the car tracks the curve
/// far better than at the full speed, and picks the speed up again after it.
#[test]
fn on_snow_the_curve_is_taken_slower_and_within_the_grip() {
    let (_, log) = drive("left_turn", Weather::Snow, baseline());
    assert_eq!(log.end, TripEnd::Completed);
    let arc = 23.89 * std::f64::consts::FRAC_PI_2;
    let in_arc = |s: f64| s > 30.0 + 5.0 && s < 30.0 + arc - 5.0;
    let arc_speed = log
        .samples
        .iter()
        .filter(|s| in_arc(s.s))
        .map(|s| s.vx)
        .fold(0.0, f64::max);
    assert!(arc_speed < 7.8, "{arc_speed} m/s in the curve");
    assert!(log.samples[0].vx > 8.2, "starts at 30 km/h");
    let ay_max = log.samples.iter().map(|s| s.ay.abs()).fold(0.0, f64::max);
    assert!(ay_max < 0.85 * 0.35 * 9.81, "{ay_max} m/s^2");
    let worst = log.samples.iter().map(|s| s.e_y.abs()).fold(0.0, f64::max);
    assert!(worst < 0.3, "peak lateral error {worst} m");
    let end_speed = log.samples.last().unwrap().vx;
    assert!(
        end_speed > 8.0,
        "back to 30 km/h after the curve: {end_speed}"
    );
    // Dry and wet roads keep the paper's constant 30 km/h.
    for w in [Weather::Sunny, Weather::Rain] {
        let (_, log) = drive("left_turn", w, baseline());
        assert!(
            log.samples.iter().all(|s| (s.vx - 30.0 / 3.6).abs() < 0.5),
            "{w:?}"
        );
    }
}

#[test]
fn keeps_a_straight_lane_while_accelerating() {
    let (_, log) = drive("acceleration", Weather::Sunny, baseline());
    assert_eq!(log.end, TripEnd::Completed);
    let worst = log.samples.iter().map(|s| s.e_y.abs()).fold(0.0, f64::max);
    assert!(worst < 0.1, "lateral error {worst:.3} m on a straight road");
    let m = trip_metrics(&log, None);
    // Follows the lead: the time-to-collision never drops below the paper's 1.5 s threshold.
    assert!(m.min_ttc.is_none_or(|t| t > 1.5), "{:?}", m.min_ttc);
    let vmax = log.samples.iter().map(|s| s.vx).fold(0.0, f64::max);
    assert!(vmax > 12.0 && vmax < 14.2, "{vmax}");
}

#[test]
fn lane_change_completes_without_leaving_the_road() {
    for style in Style::ALL {
        let m = Ranges::shipped()
            .unwrap()
            .style_matrix(style, Some(ScenarioKind::LaneChange), 0.5);
        for weather in [Weather::Sunny, Weather::Rain, Weather::Snow] {
            let (sc, log) = drive("lane_change", weather, m);
            assert_eq!(log.end, TripEnd::Completed, "{style} {weather}");
            let (lo, hi) = sc.road_edges();
            let half = 0.5 * VehicleParams::shipped().unwrap().width_m;
            for s in &log.samples {
                assert!(
                    s.road_lateral - half > lo && s.road_lateral + half < hi,
                    "{style} {weather} at s={}",
                    s.s
                );
            }
            // It really moved into the other lane and came back.
            let max_lat = log
                .samples
                .iter()
                .map(|s| s.road_lateral)
                .fold(0.0, f64::max);
            assert!(max_lat > sc.lane_width_m - 0.3, "{max_lat}");
            assert!(log.samples.last().unwrap().road_lateral.abs() < 0.3);
            // It passed the slower car with a safe time-to-collision.
            let tm = trip_metrics(&log, None);
            assert!(
                tm.min_ttc.is_none_or(|t| t > 1.5),
                "{style} {weather} ttc {:?}",
                tm.min_ttc
            );
        }
    }
}

#[test]
fn the_matrix_changes_how_the_car_drives() {
    let r = Ranges::shipped().unwrap();
    let gentle = r.style_matrix(Style::Conservative, Some(ScenarioKind::LeftTurn), 0.5);
    let sharp = r.style_matrix(Style::Aggressive, Some(ScenarioKind::LeftTurn), 0.5);
    let (_, a) = drive("left_turn", Weather::Sunny, gentle);
    let (_, b) = drive("left_turn", Weather::Sunny, sharp);
    let (ma, mb) = (trip_metrics(&a, None), trip_metrics(&b, None));
    // Tighter tracking with the aggressive weights, smoother steering with the
    // conservative ones. Tracking is compared on the curve's circular part (s =
    // 40 … 67.5 m, between its 10 m clothoids): in the clothoids the stiffer
    // steering overshoots, and its peak error there is the larger one. Since
    // the clothoids (session 22) the curve asks no curvature step, and the
    // difference is a fifth (sunny, seed 42: 0.031 vs 0.039 m; before, with
    // the step, the aggressive error was under half the conservative one).
    let arc_error = |log: &TripLog| {
        let e: Vec<f64> = log
            .samples
            .iter()
            .filter(|s| s.s > 40.0 && s.s < 67.5)
            .map(|s| s.e_y.abs())
            .collect();
        e.iter().sum::<f64>() / e.len() as f64
    };
    assert!(
        arc_error(&b) < 0.9 * arc_error(&a),
        "{} vs {}",
        arc_error(&b),
        arc_error(&a)
    );
    assert!(
        ma.mean_abs_jy < mb.mean_abs_jy,
        "{} vs {}",
        ma.mean_abs_jy,
        mb.mean_abs_jy
    );
    let (_, c) = drive(
        "acceleration",
        Weather::Sunny,
        r.style_matrix(Style::Conservative, Some(ScenarioKind::Acceleration), 0.5),
    );
    let (_, d) = drive(
        "acceleration",
        Weather::Sunny,
        r.style_matrix(Style::Aggressive, Some(ScenarioKind::Acceleration), 0.5),
    );
    let (mc, md) = (trip_metrics(&c, None), trip_metrics(&d, None));
    assert!(md.mean_abs_jx > mc.mean_abs_jx);
    // Both end up behind the lead; the aggressive gains pull away sooner
    // and harder. Past ~25 km/h the gap rule sets the speed: since a gentle
    // matrix launches gently (session 23), the conservative car falls back
    // and then closes the larger gap faster than the lead, so it passes
    // 40 km/h first (7.6 s against 8.7 s, seed 42).
    let reach = |log: &TripLog| {
        log.samples
            .iter()
            .find(|s| s.vx > 20.0 / 3.6)
            .map(|s| s.t)
            .unwrap()
    };
    assert!(reach(&d) < reach(&c), "{} vs {}", reach(&d), reach(&c));
    let peak_ax = |log: &TripLog| log.samples.iter().map(|s| s.ax).fold(f64::MIN, f64::max);
    assert!(
        peak_ax(&c) < 0.8 * peak_ax(&d),
        "launch {} vs {} m/s^2",
        peak_ax(&c),
        peak_ax(&d)
    );
}

#[test]
fn baseline_over_every_scenario_and_weather_is_physically_sensible() {
    let ctx = DriveContext::shipped().unwrap();
    let policy = FixedPolicy::new(
        "baseline",
        ctx.envelope.ranges().default_matrix(),
        &ctx.envelope,
    );
    let opts = DriveOptions {
        scenarios: vec![],
        weathers: vec![],
        instructions: vec![],
        seed: 1,
        threads: 2,
    };
    let report = run_drive(&ctx, &policy, &opts).unwrap();
    assert_eq!(report.trips.len(), 15);
    assert_eq!(report.rows.len(), 3);
    let turn = |w: Weather| {
        report
            .trips
            .iter()
            .find(|t| t.scenario == ScenarioKind::LeftTurn && t.weather == w)
            .unwrap()
            .metrics
    };
    let (sunny, snow, rain) = (
        turn(Weather::Sunny),
        turn(Weather::Snow),
        turn(Weather::Rain),
    );
    // Lower friction shows up in lateral error, and on snow in a slower curve
    // (the planner's grip cap: 27 km/h instead of 30), which is what keeps the
    // side-slip speed variance of snow down to the dry road's.
    assert!(
        snow.trip_time > sunny.trip_time + 0.5,
        "trip time snow {} sunny {}",
        snow.trip_time,
        sunny.trip_time
    );
    assert!(
        snow.sv_y < sunny.sv_y * 1.5,
        "SVy snow {} sunny {}",
        snow.sv_y,
        sunny.sv_y
    );
    assert!(
        snow.max_lateral_error > sunny.max_lateral_error,
        "{} vs {}",
        snow.max_lateral_error,
        sunny.max_lateral_error
    );
    assert!(rain.sv_y > sunny.sv_y);
    // Every weather gives its own numbers.
    for scenario in ScenarioKind::ALL {
        let values: Vec<f64> = report
            .trips
            .iter()
            .filter(|t| t.scenario == scenario)
            .map(|t| t.metrics.get(Metric::MeanAbsJy).unwrap())
            .collect();
        for i in 0..values.len() {
            for j in i + 1..values.len() {
                assert!(
                    values[i] != values[j],
                    "{scenario}: two weathers gave identical |Jy|"
                );
            }
        }
    }
    // The baseline scores exactly 100 against itself.
    assert!(
        report
            .rows
            .iter()
            .all(|r| (r.driving_score - 100.0).abs() < 1e-9)
    );
}

/// Every style at every intensity, in every weather, over five seeds (675
/// trips): each completes, within 0.35 m of its path and 1.1 times the
/// safety layer's lateral jerk (averaged over 0.1 s, as the sine test does).
/// Session 22 chose the roads' shapes and the estimator's process noise on
/// this sweep, so it is a dev set: 856 s of 2 cores, outside the default
/// suite (`cargo test --release --test closed_loop -- --ignored`).
#[test]
#[ignore = "long sweep (856 s on 2 cores): cargo test --release --test closed_loop -- --ignored"]
fn every_matrix_in_every_weather_stays_on_its_path_within_the_jerk_cap() {
    let r = Ranges::shipped().unwrap();
    let cfg = ControllerConfig::shipped().unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let table = WeatherTable::shipped().unwrap();
    let cap = drivetune::vehicle::SafetyLimits::shipped()
        .unwrap()
        .lateral_jerk_max
        .unwrap();
    let scenarios = Scenario::all().unwrap();
    let mut cases = vec![];
    for sc in &scenarios {
        for style in [Style::Conservative, Style::Moderate, Style::Aggressive] {
            for intensity in [0.0, 0.5, 1.0] {
                for weather in Weather::ALL {
                    for seed in 1..=5u64 {
                        cases.push((sc, style, intensity, weather, seed));
                    }
                }
            }
        }
    }
    let results =
        drivetune::eval::map_on_threads(&cases, 2, |_, &(sc, style, k, weather, seed)| {
            let log = run_trip(&TripSetup {
                road: drivetune::scene::SceneDescription::from_weather(weather).road(),
                scenario: sc,
                weather,
                effects: table.get(weather),
                matrix: r.style_matrix(style, Some(sc.kind), k),
                vehicle: &vp,
                controller: &cfg,
                seed,
                steering: Some(steering(&vp)),
            });
            let ay: Vec<f64> = log.samples.iter().map(|s| s.ay).collect();
            let peak_jerk = drivetune::eval::peak_jerk_of_means(&ay, log.period_s, 5);
            (
                log.end,
                trip_metrics(&log, None).max_lateral_error,
                peak_jerk,
            )
        });
    let (mut worst_error, mut worst_jerk) = (0.0f64, 0.0f64);
    for (&(sc, style, k, weather, seed), &(end, error, jerk)) in cases.iter().zip(&results) {
        let case = format!("{} {style:?} {k} {weather:?} seed {seed}", sc.name());
        assert_eq!(end, TripEnd::Completed, "{case}");
        assert!(error < 0.35, "{case}: {error} m");
        assert!(jerk <= 1.1 * cap, "{case}: {jerk} m/s3");
        worst_error = worst_error.max(error);
        worst_jerk = worst_jerk.max(jerk);
    }
    eprintln!(
        "worst peak lateral error {worst_error:.3} m, peak lateral jerk {worst_jerk:.2} m/s3"
    );
}
