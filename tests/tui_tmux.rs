//! The co-pilot end to end in a real terminal (tmux): type an instruction,
//! see the matrix change, let the trip finish, rate it, and find the rating in
//! the passenger's LanceDB memory through `drivetune memory show`.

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

#[test]
fn type_drive_rate_and_find_the_rating_in_memory() {
    if Command::new("tmux").arg("-V").output().is_err() {
        assert!(
            std::env::var_os("DRIVETUNE_REQUIRE_MODELS").is_none(),
            "tmux is missing on CI"
        );
        eprintln!("SKIPPED: tmux is not installed");
        return;
    }
    let data = tempfile::tempdir().unwrap();
    let session = format!("drivetune-test-{}", std::process::id());
    let cmd = format!(
        "{} --data-dir {} --scenario left_turn; sleep 2",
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
