//! Each view of the co-pilot rendered with ratatui's TestBackend at 80x24 and
//! 200x60 (and a tiny window), checking the content a given state must show.

use drivetune::domain::ScenarioKind;
use drivetune::policy::{Clamp, ClampReason, Param, Ranges, Style};
use drivetune::tui::{AppState, RatingDialog, TripPhase, View, draw, matrix_shown};
use drivetune::vehicle::{Takeover, TakeoverKind, Telemetry, Yields};
use ratatui::Terminal;
use ratatui::backend::TestBackend;

fn state() -> AppState {
    let r = Ranges::shipped().unwrap();
    let before = r.default_matrix();
    let after = r.style_matrix(Style::Aggressive, Some(ScenarioKind::LeftTurn), 0.5);
    let mut s = AppState::new(
        "demo",
        "Demo Passenger",
        ScenarioKind::LeftTurn,
        matrix_shown(
            &r,
            Some(ScenarioKind::LeftTurn),
            after,
            Some(before),
            Some(Style::Aggressive),
        ),
    );
    s.heard = Some("I'm late for work".into());
    s.reasoning = "I heard 'late' and read it as aggressive.".into();
    s.scene = "clear sky, daylight, dry road".into();
    s.clamps = vec![Clamp {
        param: Param::Kp,
        proposed: 9.0,
        applied: 2.0,
        reason: ClampReason::AboveMax,
    }];
    s.trip = TripPhase::Driving;
    for i in 0..200 {
        let t = i as f64 * 0.05;
        s.absorb(Telemetry {
            t,
            engaged: true,
            speed_mps: 8.0 + t * 0.1,
            accel_cmd: 0.3,
            steer_rad: 0.05 * (t).sin(),
            lateral_error_m: 0.02,
            progress: t / 12.0,
            frames_received: 900 + i,
            frames_sent: 300 + i,
            frames_dropped: 4,
            compute_ms: 0.9,
            period_ms: 20.1,
            ..Telemetry::default()
        });
    }
    s.status = "engaged: driving".into();
    s
}

fn render(s: &AppState, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    t.draw(|f| draw(f, s)).unwrap();
    let buf = t.backend().buffer().clone();
    (0..h)
        .map(|y| {
            (0..w)
                .map(|x| buf[(x, y)].symbol().to_string())
                .collect::<String>()
                + "\n"
        })
        .collect()
}

fn has(screen: &str, what: &str) {
    assert!(screen.contains(what), "'{what}' missing from:\n{screen}");
}

#[test]
fn passenger_view_shows_request_reasoning_matrix_and_clamps() {
    let s = state();
    for (w, h) in [(80, 24), (200, 60)] {
        let screen = render(&s, w, h);
        has(&screen, "I'm late for work");
        has(&screen, "Matrix in force (aggressive)");
        let kp = format!("{:.3}", s.matrix.matrix.kp);
        has(&screen, &kp);
        has(&screen, "kp");
        has(&screen, "w_steer");
        has(&screen, "EMERGENCY STOP");
        has(&screen, "ENGAGED");
        if w == 200 {
            has(&screen, "I heard 'late' and read it as aggressive.");
            has(&screen, "kp AboveMax: 9.000 -> 2.000");
            let delta = format!("{:+.3}", s.matrix.params[0].delta);
            has(&screen, &delta);
        }
    }
}

#[test]
fn monitor_view_shows_link_health_loop_timing_and_takeovers() {
    let mut s = state();
    s.view = View::Monitor;
    s.takeovers.push(Takeover {
        time_s: 4.02,
        kind: TakeoverKind::Brake,
        yields: Yields::All,
        reason: "driver brake pedal".into(),
        matrix: s.matrix.matrix,
    });
    for (w, h) in [(80, 24), (200, 60)] {
        let screen = render(&s, w, h);
        has(&screen, "Safety driver");
        has(&screen, "rx 1099");
        has(&screen, "compute 0.90 ms");
        has(&screen, "dropped    4 bad frames");
        has(&screen, "speed km/h");
        has(&screen, "takeovers  1");
        has(&screen, "[Monitor]");
        if h == 60 {
            has(&screen, "4.02 s driver brake pedal");
            has(&screen, "lateral error m");
        }
    }
    // `--realtime`: the loop line says what the loop's thread got.
    assert!(!render(&s, 200, 60).contains("real-time"));
    for (got, shown) in [
        ((true, true), "real-time  SCHED_FIFO, memory locked"),
        ((true, false), "real-time  SCHED_FIFO, not locked"),
        ((false, false), "real-time  refused: normal priority"),
    ] {
        s.telemetry.realtime = Some(got);
        has(&render(&s, 200, 60), shown);
    }
}

#[test]
fn takeover_banner_and_rating_dialog_after_the_trip() {
    let mut s = state();
    s.takeovers.push(Takeover {
        time_s: 6.5,
        kind: TakeoverKind::Steering,
        yields: Yields::All,
        reason: "driver steering".into(),
        matrix: s.matrix.matrix,
    });
    s.trip = TripPhase::Ended {
        why: "takeover (driver steering)".into(),
    };
    s.rating = Some(RatingDialog {
        rating: Some(4),
        words: "nice".into(),
        words_heard: false,
    });
    for (w, h) in [(80, 24), (200, 60)] {
        let screen = render(&s, w, h);
        has(&screen, "TAKEOVER at 6.50 s: driver steering");
        has(&screen, "Rate this trip (1-5): ****. 4");
        has(&screen, "Words (optional): nice_");
    }
}

#[test]
fn memory_view_and_help() {
    let mut s = state();
    s.view = View::Memory;
    let mut e = drivetune::memory::MemoryEntry::new("take it slow", "fog", s.matrix.matrix, "r");
    e.rating = Some(2);
    e.feedback = Some("too fast".into());
    e.scenario = Some("left_turn".into());
    s.memory_recent = vec![e.clone()];
    s.retrieved = vec![drivetune::memory::Retrieved {
        entry: e,
        similarity: 0.81,
    }];
    let screen = render(&s, 200, 60);
    has(&screen, "0.81  \"take it slow\"  rating 2  too fast");
    has(&screen, "Recent memory of this passenger");
    s.help = true;
    let screen = render(&s, 80, 24);
    has(&screen, "Keys");
    has(&screen, "Ctrl-X or F12");
}

#[test]
fn tiny_windows_do_not_panic_and_still_say_what_is_going_on() {
    let s = state();
    for (w, h) in [(20, 5), (1, 1), (59, 30), (120, 15)] {
        let screen = render(&s, w, h);
        assert!(!screen.trim().is_empty());
    }
    has(&render(&s, 40, 5), "needs 60x16");
}
