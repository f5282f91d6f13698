//! The co-pilot end to end in a real terminal (tmux): type an instruction,
//! see the matrix change, let the trip finish, rate it, and find the rating in
//! the passenger's LanceDB memory through `drivetune memory show`.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

fn tmux(args: &[&str]) -> String {
    let out = Command::new("tmux").args(args).output().expect("tmux runs");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn wait_for(session: &str, what: &str, secs: u64) -> String {
    let until = Instant::now() + Duration::from_secs(secs);
    loop {
        let screen = tmux(&["capture-pane", "-p", "-t", session]);
        if screen.contains(what) {
            return screen;
        }
        assert!(Instant::now() < until, "'{what}' never appeared:\n{screen}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn have_tmux() -> bool {
    if Command::new("tmux").arg("-V").output().is_ok() {
        return true;
    }
    common::skip_when_missing("tmux is not installed");
    false
}

/// Runs `drivetune ARGS` in a detached tmux session; the shell prints the exit
/// status afterwards, so the test sees the terminal after the app left it.
fn start(session: &str, data: &std::path::Path, args: &str) {
    let cmd = format!(
        "{} --data-dir {} {args}; echo EXIT=$?; sleep 30",
        env!("CARGO_BIN_EXE_drivetune"),
        data.display()
    );
    tmux(&[
        "new-session",
        "-d",
        "-s",
        session,
        "-x",
        "100",
        "-y",
        "30",
        &cmd,
    ]);
}

#[test]
fn bad_input_never_panics_and_always_restores_the_terminal() {
    if !have_tmux() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let id = std::process::id();
    // Keys mashed while starting up, a resize to 20x5 and back, then Ctrl-C.
    let s1 = format!("drivetune-mash-{id}");
    start(&s1, data.path(), "--scenario lane_change");
    for keys in [
        &["-l", "asdf?!@#$%^&*()_+;'\\][~`"][..],
        &[
            "Tab", "F1", "Escape", "F3", "F4", "Enter", "BSpace", "C-t", "F2", "Enter",
        ][..],
        &["-l", "é ü 中文 🙂 hurry"][..],
    ] {
        let mut a = vec!["send-keys", "-t", s1.as_str()];
        a.extend_from_slice(keys);
        tmux(&a);
    }
    tmux(&["resize-window", "-t", &s1, "-x", "20", "-y", "5"]);
    std::thread::sleep(Duration::from_millis(700));
    tmux(&["resize-window", "-t", &s1, "-x", "100", "-y", "30"]);
    wait_for(&s1, "Matrix in force", 20);
    tmux(&["send-keys", "-t", &s1, "C-c"]);
    let screen = wait_for(&s1, "EXIT=", 10);
    tmux(&["kill-session", "-t", &s1]);
    assert!(screen.contains("EXIT=0"), "{screen}");
    assert!(!screen.contains("panicked"), "{screen}");
    assert!(
        !screen.contains("Matrix in force"),
        "the screen was left: {screen}"
    );

    // A passenger without a profile: a clear error, before any screen.
    let s2 = format!("drivetune-noprofile-{id}");
    start(&s2, data.path(), "--user nobody");
    let screen = wait_for(&s2, "EXIT=", 10);
    tmux(&["kill-session", "-t", &s2]);
    assert!(
        screen.contains("no profile for passenger 'nobody'"),
        "{screen}"
    );
    assert!(screen.contains("EXIT=1"), "{screen}");

    // A memory that cannot be opened: said on screen, the ride goes on.
    let blocked = data.path().join("not-a-directory");
    std::fs::write(&blocked, "x").unwrap();
    let s3 = format!("drivetune-nomemory-{id}");
    start(&s3, data.path(), &format!("--memory {}", blocked.display()));
    let screen = wait_for(&s3, "memory unavailable", 20);
    assert!(screen.contains("Matrix in force"), "{screen}");
    tmux(&["send-keys", "-t", &s3, "C-q"]);
    let screen = wait_for(&s3, "EXIT=", 10);
    tmux(&["kill-session", "-t", &s3]);
    assert!(screen.contains("EXIT=0"), "{screen}");
    assert_eq!(
        std::fs::read_to_string(&blocked).unwrap(),
        "x",
        "nothing overwritten"
    );
}

#[test]
fn type_drive_rate_and_find_the_rating_in_memory() {
    if !have_tmux() {
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let session = format!("drivetune-test-{}", std::process::id());
    let cmd = format!(
        "{} --data-dir {} --scenario left_turn --realtime; sleep 2",
        env!("CARGO_BIN_EXE_drivetune"),
        data.path().display()
    );
    tmux(&[
        "new-session",
        "-d",
        "-s",
        &session,
        "-x",
        "120",
        "-y",
        "40",
        &cmd,
    ]);
    let kill = || tmux(&["kill-session", "-t", &session]);
    let screen = wait_for(&session, "Matrix in force", 30);
    assert!(
        screen.contains("(moderate)"),
        "the demo passenger starts standard:\n{screen}"
    );
    // The trip engages on its own shortly after start-up, and its "engaged:
    // driving" takes the status line; waiting for it first keeps that from
    // replacing the decision's status before the capture below (a CI run
    // once caught the engage landing within one 200 ms poll of the answer).
    wait_for(&session, "engaged: driving", 30);
    tmux(&[
        "send-keys",
        "-t",
        &session,
        "-l",
        "hurry up, I'm late for my flight",
    ]);
    tmux(&["send-keys", "-t", &session, "Enter"]);
    let screen = wait_for(&session, "(aggressive)", 15);
    assert!(screen.contains("new matrix in force"), "{screen}");
    // The screen keeps its frame rate (30 Hz asked) through the decision.
    tmux(&["send-keys", "-t", &session, "F3"]);
    let read_fps = |screen: &str| -> f64 {
        screen
            .split("screen ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0.0)
    };
    // The counter covers whole seconds: wait for the first one to pass.
    let until = Instant::now() + Duration::from_secs(5);
    let (mut fps, mut screen) = (0.0, String::new());
    while fps == 0.0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(300));
        screen = tmux(&["capture-pane", "-p", "-t", &session]);
        fps = read_fps(&screen);
    }
    assert!(fps >= 20.0, "{fps} fps:\n{screen}");
    // `--realtime`: the monitor says what the loop's thread got (granted
    // or refused, depending on the machine's limits).
    assert!(screen.contains("real-time  "), "{screen}");
    tmux(&["send-keys", "-t", &session, "F2"]);
    // The left turn takes about 13 s of real time.
    wait_for(&session, "Rate this trip", 60);
    tmux(&["send-keys", "-t", &session, "4"]);
    tmux(&["send-keys", "-t", &session, "-l", "quick but fine"]);
    tmux(&["send-keys", "-t", &session, "Enter"]);
    wait_for(&session, "rating 4 saved", 10);
    tmux(&["send-keys", "-t", &session, "C-c"]);
    std::thread::sleep(Duration::from_millis(500));
    kill();
    let out = Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .arg("--data-dir")
        .arg(data.path())
        .args(["memory", "show", "--user", "demo", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(rows[0]["instruction"], "hurry up, I'm late for my flight");
    assert_eq!(rows[0]["rating"], 4);
    assert_eq!(rows[0]["feedback"], "quick but fine");
    assert_eq!(rows[0]["style"], "aggressive");
    assert!(rows[0]["metrics"].as_str().unwrap().contains("trip_time_s"));
}
