//! `drivetune eval paper --quick` as a user runs it. In a test binary of its
//! own: beside another test's model it shared the two cores with a second
//! llama.cpp team, and both ran several times slower (session 17: 960 s for
//! tests/cli.rs with it, ~330 s without).

mod common;

use common::drivetune;

/// `eval paper --quick`: every table and figure of the report is there and
/// well formed (the figures parse as SVG), and a few invariants hold; the
/// numbers themselves are the full run's (docs/results/).
#[test]
fn eval_paper_quick_writes_the_report_the_json_and_valid_svgs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let stdout = common::stdout_of(
        drivetune("cli-paper")
            .args(["eval", "paper", "--quick", "--out"])
            .arg(&out),
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert_eq!(stdout.trim_end().lines().next(), report.lines().next());
    for section in [
        "## Table 1",
        "## Command alignment",
        "## Latency per decision",
        "## Takeover rate by directness level",
        "## Memory ablation",
        "## Ratings",
        "## Simulator fidelity",
        "## Figures",
    ] {
        assert!(report.contains(section), "no {section} in\n{report}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(v["provenance"]["quick"], true);
    assert_eq!(v["provenance"]["seeds"].as_array().unwrap().len(), 2);
    assert!(!v["provenance"]["commit"].as_str().unwrap().is_empty());
    let table1 = v["table1"].as_array().unwrap();
    assert_eq!(table1.len(), 6, "3 scenarios x (baseline, builtin)");
    for row in table1 {
        let s = &row["driving_score"];
        if row["policy"] == "baseline" {
            // The baseline scores 100 by definition, whatever the seed.
            assert!((s["mean"].as_f64().unwrap() - 100.0).abs() < 1e-9, "{row}");
            assert!(s["sd"].as_f64().unwrap() < 1e-9);
        } else {
            assert_eq!(s["n"], 2, "{row}");
            assert!(
                row["command_alignment"]["mean"].as_f64().unwrap() > 80.0,
                "{row}"
            );
        }
    }
    let latency = v["latency"].as_array().unwrap();
    assert!(latency[0]["p50_ms"].as_f64().unwrap() > 0.0);
    assert!(latency[1]["skipped"].as_str().unwrap().contains("--quick"));
    assert_eq!(v["takeover"].as_array().unwrap().len(), 3);
    assert_eq!(v["takeover"][2]["paper_system"], 8.33);
    assert_eq!(v["ablation"].as_array().unwrap().len(), 3);
    // The CommonRoad comparison (python3 and the package are CI's, scripts/setup.sh):
    // within 5 % where both models claim validity.
    let fidelity = v["fidelity"].as_array().unwrap();
    assert_eq!(fidelity.len(), 8, "{}", v["fidelity_skipped"]);
    for row in fidelity
        .iter()
        .filter(|r| r["equal_axle_stiffness"] == true)
    {
        let rms = row["rms_ay_difference_pct_of_peak"].as_f64().unwrap();
        assert!(rms < 5.0, "{row}");
    }
    let figures: Vec<&str> = v["figures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    for name in [
        "trace_acceleration.svg",
        "trace_lane_change.svg",
        "trace_left_turn.svg",
        "takeover_by_level.svg",
        "memory_ablation.svg",
        "latency.svg",
    ] {
        assert!(figures.contains(&name), "{figures:?}");
        assert!(report.contains(&format!("]({name})")), "{name} not shown");
    }
    let trace = std::fs::read_to_string(out.join("trace_left_turn.svg")).unwrap();
    assert_eq!(
        trace.matches("<polyline").count(),
        4 * 5 * 2,
        "4 signals x 5 weathers x 2 trips"
    );
    // Every figure is well-formed XML whose root is an <svg> element.
    let parse = std::process::Command::new("python3")
        .arg("-c")
        .arg("import sys, xml.etree.ElementTree as E\nfor f in sys.argv[1:]:\n    r = E.parse(f).getroot()\n    assert r.tag.endswith('svg'), (f, r.tag)\nprint(len(sys.argv) - 1)")
        .args(figures.iter().map(|f| out.join(f)))
        .output()
        .unwrap();
    assert!(
        parse.status.success(),
        "{}",
        String::from_utf8_lossy(&parse.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&parse.stdout).trim(),
        figures.len().to_string()
    );
}
