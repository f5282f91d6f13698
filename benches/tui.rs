//! One full frame of the co-pilot screen at 200x60 (every view), drawn into
//! ratatui's TestBackend: the renderer's cost without the terminal's.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use drivetune::domain::ScenarioKind;
use drivetune::policy::{Ranges, Style};
use drivetune::tui::{AppState, View, draw, matrix_shown};
use drivetune::vehicle::Telemetry;
use ratatui::Terminal;
use ratatui::backend::TestBackend;

fn busy_state() -> AppState {
    let r = Ranges::shipped().unwrap();
    let m = r.style_matrix(Style::Aggressive, Some(ScenarioKind::LeftTurn), 0.5);
    let mut s = AppState::new(
        "demo",
        "Demo Passenger",
        ScenarioKind::LeftTurn,
        matrix_shown(
            &r,
            Some(ScenarioKind::LeftTurn),
            m,
            Some(r.default_matrix()),
            Some(Style::Aggressive),
        ),
    );
    s.reasoning = "I heard 'late' and 'hurry' and read it as aggressive; the camera shows rain, so I am gentler within that style. ".repeat(4);
    // A full chart window: 20 s at 50 Hz.
    for i in 0..1000 {
        let t = i as f64 * 0.02;
        s.absorb(Telemetry {
            t,
            engaged: true,
            speed_mps: 8.0 + (t * 0.3).sin(),
            accel_cmd: (t * 0.5).cos(),
            steer_rad: 0.1 * (t * 0.2).sin(),
            lateral_error_m: 0.05 * (t * 0.7).sin(),
            ..Telemetry::default()
        });
    }
    s
}

fn frame(c: &mut Criterion) {
    let mut s = busy_state();
    let mut term = Terminal::new(TestBackend::new(200, 60)).unwrap();
    for (view, name) in [
        (View::Passenger, "passenger"),
        (View::Monitor, "monitor"),
        (View::Memory, "memory"),
    ] {
        s.view = view;
        c.bench_function(&format!("tui_frame_200x60_{name}"), |b| {
            b.iter(|| {
                term.draw(|f| draw(f, &s)).unwrap();
                black_box(term.backend().buffer().area);
            })
        });
    }
}

criterion_group!(benches, frame);
criterion_main!(benches);
