//! Control-side speed: one MPC solve (N = 50) with clarabel, the identical QP
//! with OSQP, one full control tick, and one whole scenario run.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};

use drivetune::control::{
    ControllerConfig, LateralError, LateralMpc, MotionController, Observation,
};
use drivetune::domain::ScenarioKind;
use drivetune::policy::Ranges;
use drivetune::sim::{Scenario, TripSetup, VehicleParams, Weather, WeatherTable, run_trip};

fn representative_qp(mpc: &LateralMpc) -> drivetune::control::CondensedQp {
    // Entering the 23.89 m curve at 30 km/h, 0.2 m off the path.
    let err = LateralError {
        e_y: 0.2,
        e_psi: -0.03,
        steer: 0.05,
        last_command: 0.06,
    };
    let curvature: Vec<f64> = (0..mpc.horizon())
        .map(|k| if k < 10 { 0.0 } else { 1.0 / 23.89 })
        .collect();
    let m = Ranges::shipped().unwrap().default_matrix();
    mpc.condense(&err, 8.33, &curvature, &m).unwrap()
}

fn mpc_solvers(c: &mut Criterion) {
    let cfg = ControllerConfig::shipped().unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let mut mpc = LateralMpc::new(&cfg.mpc, &vp.chassis());
    let qp = representative_qp(&mpc);
    mpc.solve_condensed(&qp).unwrap();

    let mut group = c.benchmark_group("mpc_qp_n50");
    group.bench_function("clarabel", |b| {
        b.iter(|| black_box(mpc.solve_condensed(black_box(&qp)).unwrap().steer_cmd))
    });

    // The identical QP in OSQP's form: l <= A x <= u with l = -inf.
    let p = osqp::CscMatrix {
        nrows: qp.n,
        ncols: qp.n,
        indptr: qp.p_colptr.clone().into(),
        indices: qp.p_rowval.clone().into(),
        data: qp.p_nzval.clone().into(),
    };
    let a = osqp::CscMatrix {
        nrows: qp.m(),
        ncols: qp.n,
        indptr: qp.a_colptr.clone().into(),
        indices: qp.a_rowval.clone().into(),
        data: qp.a_nzval.clone().into(),
    };
    let lower = vec![-f64::INFINITY; qp.m()];
    let settings = osqp::Settings::default()
        .verbose(false)
        .eps_abs(1e-6)
        .eps_rel(1e-6)
        .polish(true)
        .warm_start(false);
    let mut prob = osqp::Problem::new(p, &qp.q, a, &lower, &qp.b, &settings).unwrap();
    let reference = mpc.solve_condensed(&qp).unwrap().steer_cmd;
    let x = match prob.solve() {
        osqp::Status::Solved(s) | osqp::Status::SolvedInaccurate(s) => s.x()[0],
        _ => f64::NAN,
    };
    assert!(
        (x - reference).abs() < 1e-3,
        "OSQP {x} vs clarabel {reference}: not the same QP"
    );
    group.bench_function("osqp", |b| {
        b.iter(|| {
            prob.update_lin_cost(black_box(&qp.q));
            match prob.solve() {
                osqp::Status::Solved(s) | osqp::Status::SolvedInaccurate(s) => black_box(s.x()[0]),
                _ => f64::NAN,
            }
        })
    });
    group.finish();

    c.bench_function("mpc_condense_and_solve_n50", |b| {
        let err = LateralError {
            e_y: 0.2,
            e_psi: -0.03,
            steer: 0.05,
            last_command: 0.06,
        };
        let curvature = vec![1.0 / 23.89; mpc.horizon()];
        let m = Ranges::shipped().unwrap().default_matrix();
        b.iter(|| black_box(mpc.solve(&err, 8.33, &curvature, &m).unwrap().steer_cmd))
    });
}

fn control_tick(c: &mut Criterion) {
    let cfg = ControllerConfig::shipped().unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let mut ctrl = MotionController::new(&cfg, &vp.chassis());
    let sc = Scenario::by_name("left_turn").unwrap();
    let m = Ranges::shipped().unwrap().default_matrix();
    c.bench_function("control_tick", |b| {
        b.iter(|| {
            // What the loop does each period: sample the path ahead, plan, PID, MPC.
            let curvature_ahead = ctrl
                .preview_distances(8.33)
                .map(|d| sc.reference.at(35.0 + d).kappa)
                .collect();
            let obs = Observation {
                speed_mps: 8.33,
                target_speed_mps: 8.33,
                e_y: 0.1,
                e_psi: 0.01,
                steer: 0.1,
                curvature_ahead,
                lead: None,
                visibility_m: 200.0,
                road_friction: None,
            };
            black_box(ctrl.step(&obs, &m))
        })
    });
}

fn scenario_run(c: &mut Criterion) {
    let cfg = ControllerConfig::shipped().unwrap();
    let safety = drivetune::vehicle::SafetyLimits::shipped().unwrap();
    let vp = VehicleParams::shipped().unwrap();
    let weather = WeatherTable::shipped().unwrap();
    let m = Ranges::shipped().unwrap().default_matrix();
    let mut group = c.benchmark_group("scenario_run");
    group.sample_size(10);
    for name in ScenarioKind::ALL {
        let sc = Scenario::of(name).unwrap();
        group.bench_function(name.name(), |b| {
            b.iter(|| {
                let setup = TripSetup {
                    road: drivetune::scene::SceneDescription::from_weather(Weather::Sunny).road(),
                    scenario: &sc,
                    weather: Weather::Sunny,
                    effects: weather.get(Weather::Sunny),
                    matrix: m,
                    vehicle: &vp,
                    controller: &cfg,
                    seed: 1,
                    steering: Some(safety.steering(&vp.chassis())),
                };
                black_box(run_trip(&setup).samples.len())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, mpc_solvers, control_tick, scenario_run);
criterion_main!(benches);
