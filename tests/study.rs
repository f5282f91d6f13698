//! The simulated-passenger study (`drivetune eval study`): the paper's
//! takeover and memory-ablation experiments on passengers the project ships
//! and on passengers it has never seen, the takeover path through CAN and
//! memory, determinism.

mod common;

use std::path::Path;

use common::{drivetune, json_output};
use drivetune::eval::{Arm, SimulatedPassenger, StudyOptions, StudyReport, StudySystem, run_study};
use drivetune::memory::{HashEmbedder, MemoryStore};
use drivetune::policy::{BuiltinModel, Envelope};
use drivetune::sim::Weather;

fn study_json(passengers: &str, out: &Path) -> serde_json::Value {
    json_output(
        drivetune("study")
            .args(["eval", "study", "--json", "--passengers"])
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join(passengers))
            .arg("--out")
            .arg(out),
    )
}

/// Takeovers fall at every directness level, and memory lowers them
/// further (`memory_strictly`) or at least never raises them.
fn assert_the_papers_orderings(v: &serde_json::Value, memory_strictly: bool) {
    for level in ["1", "2", "3"] {
        let r = &v["takeover_rate"]["by_level"][level];
        let (b, s) = (
            r["baseline"].as_f64().unwrap(),
            r["system"].as_f64().unwrap(),
        );
        assert!(s < b, "level {level}: system {s} % vs baseline {b} %");
    }
    let a = &v["ablation"];
    let (b, without, with) = (
        a["baseline"].as_f64().unwrap(),
        a["without_memory"].as_f64().unwrap(),
        a["with_memory"].as_f64().unwrap(),
    );
    assert!(
        b > without,
        "ablation: baseline {b} vs without memory {without}"
    );
    if memory_strictly {
        assert!(without > with, "ablation {b} > {without} > {with}");
    } else {
        assert!(without >= with, "ablation {b} > {without} >= {with}");
    }
    assert!(
        v["ratings"]["overall"]["wilcoxon"]["p_value"]
            .as_f64()
            .unwrap()
            < 0.05,
        "{v}"
    );
}

#[test]
fn on_passengers_never_seen_the_system_cuts_takeovers_and_memory_never_raises_them() {
    let out = tempfile::tempdir().unwrap();
    let v = study_json("tests/data/study_unseen", out.path());
    eprintln!("unseen: {}", v["takeover_rate"]);
    assert_eq!(v["passengers"], 4);
    // Baseline / without / with memory: 27.8 / 16.7 / 16.7 % at first, 27.8 /
    // 13.9 / 8.3 with the gentle launch (session 23), 27.8 / 5.6 / 5.6 with the
    // relaxed headway (session 24; measured once, nothing chosen on these
    // four). Memory ties now because the system leaves it nothing to mend:
    // what is left is mei's lane changes, too close to the slower lead before
    // the car pulls out, which no matrix changes (README, Known gaps).
    assert_the_papers_orderings(&v, false);
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("results.json")).unwrap())
            .unwrap();
    let trips = written["trips"].as_array().unwrap();
    assert!(!trips.is_empty());
    let with_memory: Vec<_> = trips
        .iter()
        .filter(|t| t["arm"] == "with_memory" && t["takeover"] == true)
        .collect();
    for t in &with_memory {
        assert_eq!(
            (t["scenario"].as_str(), t["felt"].as_str()),
            (Some("lane_change"), Some("too_close")),
            "a takeover memory should have mended: {t}"
        );
    }
    for file in [
        "results.json",
        "table.md",
        "takeover_by_level.svg",
        "memory_ablation.svg",
        "ratings.svg",
    ] {
        assert!(out.path().join(file).is_file(), "{file} missing");
    }
    let svg = std::fs::read_to_string(out.path().join("memory_ablation.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("with memory"));
}

/// The shipped seven are the passengers `eval paper` runs over five seeds;
/// this one-seed check took 420 s of the suite on 2 cores (session 18; 197 s
/// in session 23), so it is the long acceptance run: `cargo test --release
/// --test study -- --ignored`. The four unseen passengers above are held to
/// the same orderings in every suite run.
#[test]
#[ignore = "long acceptance run (200 s on 2 cores): cargo test --release --test study -- --ignored"]
fn on_the_shipped_seven_the_system_cuts_takeovers_and_memory_never_raises_them() {
    let out = tempfile::tempdir().unwrap();
    let v = study_json("profiles/study", out.path());
    eprintln!(
        "shipped: {} {} ({} s)",
        v["takeover_rate"], v["ablation"], v["elapsed_s"]
    );
    assert_eq!(v["passengers"], 7);
    assert!(v["trips"].as_u64().unwrap() >= 7 * 3 * 5 * 3);
    // Memory ties on these seven (3.8 % with and without, session 23): the
    // only system takeovers left are eli's lane changes, too close to the
    // slower lead before the car pulls out (time to collision 4.3 s against
    // the 4.6 s she bears when asking for care), which no matrix changes —
    // the planner's speed, not the controllers', sets it.
    assert_the_papers_orderings(&v, false);
}

fn passenger(toml: &str) -> SimulatedPassenger {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.toml");
    std::fs::write(&path, toml).unwrap();
    SimulatedPassenger::load(&path).unwrap()
}

const FRAGILE: &str = r#"
name = "fragile"
urgency = 0.5
[tolerance]
accel_mps2 = 0.5
decel_mps2 = 0.5
jerk_mps3 = 0.5
lat_accel_mps2 = 0.5
lat_jerk_mps3 = 0.5
min_time_gap_s = 1.0
min_ttc_s = 2.0
[[instructions]]
text = "Please take the turn slowly"
level = 1
scenario = "left_turn"
style = "conservative"
"#;

fn study(passengers: &[SimulatedPassenger], seed: u64, dir: &Path) -> StudyReport {
    let system = StudySystem {
        model: std::sync::Arc::new(BuiltinModel::shipped().unwrap()),
        envelope: Envelope::shipped().unwrap(),
    };
    let opts = StudyOptions {
        trips_per_instruction: 1,
        memory: true,
        seed,
        weather: Weather::Sunny,
        k: 3,
        work_dir: dir.to_path_buf(),
        threads: 2,
        progress: None,
    };
    run_study(passengers, Some(&system), "builtin", &opts).unwrap()
}

#[test]
fn a_study_takeover_is_an_override_frame_on_the_bus_and_a_takeover_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    let report = study(&[passenger(FRAGILE)], 1, dir.path());
    let trip = report
        .trips
        .iter()
        .find(|t| t.arm == Arm::WithMemory)
        .expect("a with-memory trip");
    assert!(trip.takeover, "{trip:?}");
    assert_eq!(trip.ratings.overall, 1);
    // On the bus: the node's DBW_STATUS says the driver took a control.
    let log = std::fs::read_to_string(trip.candump_log.as_ref().expect("log kept")).unwrap();
    let dbc = drivetune::can::Dbc::shipped().unwrap();
    let overridden = log
        .lines()
        .filter_map(|l| drivetune::can::parse_line(l).ok())
        .filter_map(|l| dbc.decode(&l.frame).ok())
        .any(|(m, v)| {
            m.name == "DBW_STATUS"
                && ["OVERRIDE_BRAKE", "OVERRIDE_ACCEL", "OVERRIDE_STEER"]
                    .iter()
                    .any(|s| v[*s] == 1.0)
        });
    assert!(overridden, "no override frame in the trip's candump log");
    // In memory: that trip's row says takeover, with the passenger's words.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let store = rt
        .block_on(MemoryStore::open(
            &dir.path().join("memory/fragile").display().to_string(),
            std::sync::Arc::new(HashEmbedder::shipped().unwrap()),
        ))
        .unwrap();
    let row = rt
        .block_on(store.get("fragile", trip.memory_id.as_ref().unwrap()))
        .unwrap()
        .expect("the trip's memory row");
    assert!(row.takeover);
    assert_eq!(row.rating, Some(1));
    assert_eq!(row.feedback.as_deref(), Some(trip.words.as_str()));
}

#[test]
fn the_same_seed_gives_the_same_study() {
    let unseen = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/study_unseen/mei.toml");
    let p = vec![SimulatedPassenger::load(&unseen).unwrap()];
    let key = |r: &StudyReport| {
        r.trips
            .iter()
            .map(|t| (t.arm, t.takeover, t.ratings, t.matrix, t.words.clone()))
            .collect::<Vec<_>>()
    };
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let first = study(&p, 7, a.path());
    let again = study(&p, 7, b.path());
    assert_eq!(key(&first), key(&again));
    assert_eq!(first.ablation, again.ablation);
}

#[test]
fn a_bad_passenger_file_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("x.toml"),
        FRAGILE.replace("level = 1", "level = 7"),
    )
    .unwrap();
    let out = drivetune("study")
        .args(["eval", "study", "--passengers"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("x.toml") && err.contains("level 7"), "{err}");
    let empty = tempfile::tempdir().unwrap();
    let out = drivetune("study")
        .args(["eval", "study", "--passengers"])
        .arg(empty.path())
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("no passenger files"));
}
