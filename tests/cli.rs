//! The `drivetune` binary as a user runs it.

mod common;

use common::{data_dir_name, drivetune, json_output, sweep_stale_data_dirs};

#[test]
fn eval_drive_json_is_one_object_with_the_table() {
    let v = json_output(drivetune("cli").args([
        "eval",
        "drive",
        "--policy",
        "baseline",
        "--scenario",
        "left_turn",
        "--weather",
        "sunny,snow",
        "--json",
    ]));
    assert_eq!(v["policy"], "baseline");
    assert_eq!(v["trips"].as_array().unwrap().len(), 2);
    assert_eq!(v["rows"][0]["scenario"], "left_turn");
    assert!(
        v["rows"][0]["metrics"]["max_lateral_error"]
            .as_f64()
            .unwrap()
            > 0.0
    );
}

#[test]
fn eval_drive_with_a_matrix_and_instructions_writes_all_outputs() {
    let out_dir = tempfile::tempdir().unwrap();
    let instructions = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/instructions/dev.jsonl");
    let out = drivetune("cli")
        .args([
            "eval",
            "drive",
            "--policy",
            "0.5,0.05,0.01,0.4,0.03,4.0",
            "--scenario",
            "acceleration",
        ])
        .args([
            "--weather",
            "sunny,fog",
            "--instructions",
            instructions,
            "--out",
        ])
        .arg(out_dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("| acceleration | baseline |"), "{table}");
    assert!(table.contains("matrix[0.5,0.05,0.01,0.4,0.03,4.0]"));
    for f in ["results.json", "trips.csv", "table.md"] {
        assert!(
            out_dir.path().join(f).metadata().unwrap().len() > 100,
            "{f}"
        );
    }
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.path().join("results.json")).unwrap(),
    )
    .unwrap();
    let rows = json["rows"].as_array().unwrap();
    let ours = rows.iter().find(|r| r["policy"] != "baseline").unwrap();
    // A conservative matrix, scored against conservative/moderate/aggressive instructions.
    assert!(ours["command_alignment"].as_f64().unwrap() > 0.0);
    // A fixed matrix is never more conservative in fog than in sun.
    assert_eq!(ours["scenario_alignment"].as_f64().unwrap(), 0.0);
}

#[test]
fn bad_arguments_are_clear_errors() {
    let out = drivetune("cli")
        .args(["eval", "drive", "--policy", "fast"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("neither baseline, builtin, llm, llm-style, llm-full nor a matrix"),
        "{err}"
    );
    let out = drivetune("cli")
        .args(["eval", "drive", "--weather", "hail"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown weather"));
    let out = drivetune("cli")
        .args(["eval", "drive", "--scenario", "roundabout"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown scenario"));
    let out = drivetune("cli")
        .args(["eval", "drive", "--instructions", "/nonexistent.jsonl"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.jsonl"));
}

#[test]
fn the_demo_runs_with_no_arguments_and_no_model_files() {
    let out = drivetune("cli").output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("read it as aggressive") && text.contains("read it as conservative"),
        "{text}"
    );
    assert!(text.contains("| left_turn | builtin |"), "{text}");
    // Nothing but the program's own output on the terminal: logs go to the data folder.
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn can_replay_plays_a_candump_log_onto_a_udp_link() {
    use drivetune::can::transport::{CanTransport, UdpLink};
    use std::time::Duration;
    let mut listener = UdpLink::listen("127.0.0.1:0".parse().unwrap()).unwrap();
    let addr = listener.local_addr().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("trip.log");
    let mut text = String::new();
    for i in 0..50u32 {
        text.push_str(&format!(
            "({:.6}) can0 {:03X}#{:02X}00\n",
            5.0 + i as f64 * 0.002,
            0x100 + i,
            i
        ));
    }
    text.push_str("this line is not a frame\n");
    std::fs::write(&log, text).unwrap();
    let out = json_output(
        drivetune("replay")
            .args(["can", "replay", "--speed", "0", "--can"])
            .arg(format!("udp:{addr}"))
            .arg(&log),
    );
    assert_eq!(out["sent"], 50, "{out}");
    assert_eq!(out["skipped"], 1, "{out}");
    let ids: Vec<u32> = std::iter::from_fn(|| listener.recv(Duration::from_millis(200)).unwrap())
        .map(|f| f.id)
        .collect();
    assert_eq!(
        ids,
        (0..50).map(|i| 0x100 + i).collect::<Vec<_>>(),
        "same frames, same order"
    );
}

/// The policy engine's acceptance check (issue 3): on the dev set the built-in
/// model drives at least as well as the baseline matrix in every scenario,
/// and is more conservative in adverse weather than in sunshine. A long run
/// (440 s of CI's 2 cores), so outside the default suite: `eval paper`'s full
/// run measures the same on the sealed set (docs/results/), and
/// tests/paper.rs drives a few requests per scenario in every suite run.
#[test]
#[ignore = "long acceptance run (440 s on 2 cores): cargo test --release --test cli -- --ignored"]
fn eval_drive_builtin_scores_at_least_the_baseline_in_every_scenario() {
    // Every fourth line of the dev set (175 requests: every scenario, style
    // and level). The whole set took 937 s of CI here (session 17), the
    // quarter a fourth of it; the whole set is eval drive's own job.
    let dev = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/instructions/dev.jsonl"
    ))
    .unwrap();
    let quarter: Vec<&str> = dev.lines().step_by(4).collect();
    let dir = tempfile::tempdir().unwrap();
    let instructions = dir.path().join("dev_quarter.jsonl");
    std::fs::write(&instructions, quarter.join("\n") + "\n").unwrap();
    let v = json_output(
        drivetune("cli")
            .args(["eval", "drive", "--policy", "builtin", "--instructions"])
            .arg(&instructions)
            .arg("--json"),
    );
    let rows = v["rows"].as_array().unwrap();
    let builtin: Vec<_> = rows.iter().filter(|r| r["policy"] == "builtin").collect();
    assert_eq!(builtin.len(), 3, "{rows:?}");
    for r in builtin {
        let score = r["driving_score"].as_f64().unwrap();
        let aligned = r["scenario_alignment"].as_f64().unwrap();
        assert!(score >= 100.0, "{}: driving score {score}", r["scenario"]);
        assert!(
            aligned >= 90.0,
            "{}: scenario alignment {aligned}",
            r["scenario"]
        );
        assert_eq!(r["completed_rate"].as_f64().unwrap(), 100.0);
    }
}

/// `eval alignment` over several sets in one table: `--every` reads every
/// Nth line of each file, and the JSON says which set and stride a run had
/// and what its summary counts (fallbacks, clamped answers, latency).
#[test]
fn eval_alignment_reads_every_nth_line_of_each_set() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/instructions");
    let sets = format!("{dir}/dev.jsonl,{dir}/fresh9.jsonl");
    let v = json_output(drivetune("cli").args([
        "eval",
        "alignment",
        "--policy",
        "builtin",
        "--instructions",
        &sets,
        "--every",
        "100,50",
        "--json",
    ]));
    let runs = v.as_array().unwrap();
    assert_eq!(runs.len(), 2);
    // 700 lines read every 100th: 7; 100 lines every 50th: 2.
    assert_eq!(runs[0]["report"]["summary"]["n"], 7);
    assert_eq!(runs[1]["report"]["summary"]["n"], 2);
    assert!(runs[0]["set"].as_str().unwrap().ends_with("(every 100th)"));
    let s = &runs[0]["report"]["summary"];
    assert_eq!(s["fallbacks"], 0);
    assert_eq!(s["own_style_hit_rate"], s["style_hit_rate"]);
    assert!(s["clamped"].as_u64().unwrap() <= 7);
    assert!(s["latency_p99_ms"].as_f64().unwrap() >= s["latency_p50_ms"].as_f64().unwrap());
}

/// Flags that cannot mean anything are refused with the reason.
#[test]
fn eval_alignment_refuses_meaningless_variants() {
    let dev = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/instructions/dev.jsonl");
    for (args, why) in [
        (
            vec!["--policy", "builtin+3shot"],
            "few-shot is for the language models",
        ),
        (
            vec!["--policy", "llm+threeshot"],
            "after '+' write the number of examples",
        ),
        (vec!["--every", "2,3"], "2 values for 1 instruction files"),
        (vec!["--every", "0"], "--every counts from 1"),
    ] {
        let out = drivetune("cli")
            .args(["eval", "alignment", "--instructions", dev])
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?} was accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(why), "{args:?}: {stderr}");
    }
}

#[test]
fn the_data_folders_of_ended_test_processes_are_swept() {
    let tmp = tempfile::tempdir().unwrap();
    // No process has this id: Linux caps pids at 2^22.
    let ended = tmp.path().join(data_dir_name("cli", u32::MAX));
    let running = tmp.path().join(data_dir_name("cli", std::process::id()));
    let unrelated = tmp.path().join("drivetune-notes");
    for d in [&ended, &running, &unrelated] {
        std::fs::create_dir_all(d.join("logs")).unwrap();
    }
    sweep_stale_data_dirs(tmp.path());
    assert!(!ended.exists(), "an ended process's folder stays");
    assert!(running.exists(), "a running process's folder was removed");
    assert!(
        unrelated.exists(),
        "a folder not named by a test was removed"
    );
}
