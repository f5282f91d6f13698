//! Simulator fidelity against a reference: our vehicle model and CommonRoad's
//! single-track model (`vehicle_dynamics_st`, PyPI
//! commonroad-vehicle-models==3.0.2, which scripts/setup.sh installs) on the
//! same open-loop manoeuvres (assets/sim/manoeuvres.toml), the reference given
//! our parameters and the road-wheel angle our actuators delivered
//! (scripts/commonroad_compare.py).

use std::process::Command;

use serde_json::Value;

fn compare(manoeuvre: &str, equal_axle_stiffness: bool) -> Value {
    let root = env!("CARGO_MANIFEST_DIR");
    let probe = Command::new("python3")
        .args([
            "-c",
            "from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st",
        ])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        _ => panic!(
            "python3 with CommonRoad's vehicle models is needed for this test: pip install commonroad-vehicle-models==3.0.2 (scripts/setup.sh does)"
        ),
    }
    let mut args = vec!["sim", "manoeuvre", manoeuvre];
    if equal_axle_stiffness {
        args.push("--equal-axle-stiffness");
    }
    let ours = crate::common::stdout_of(Command::new(env!("CARGO_BIN_EXE_drivetune")).args(&args));
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run.json");
    std::fs::write(&run, ours).unwrap();
    let out = crate::common::stdout_of(
        Command::new("python3")
            .arg(format!("{root}/scripts/commonroad_compare.py"))
            .arg(&run),
    );
    let v: Value = serde_json::from_str(&out).unwrap();
    eprintln!("{manoeuvre} (equal axle stiffness {equal_axle_stiffness}): {v}");
    v
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64()
        .unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

/// Where both models claim validity (linear tyres, one normalised stiffness
/// for both axles, the same speed profile), the lateral dynamics agree: peak
/// lateral acceleration and yaw rate within 1 %, the RMS difference of the
/// lateral acceleration within 2 % of its peak (the goal is 5 %).
#[test]
fn the_lateral_dynamics_match_commonroads_single_track_model() {
    for m in ["step-steer", "sine-steer", "left-turn"] {
        let v = compare(m, true);
        for what in ["peak_ay", "peak_yaw_rate", "final_ay"] {
            let d = num(&v, &[what, "difference_pct"]);
            assert!(d.abs() < 1.0, "{m}: {what} differs by {d:.2} %");
        }
        let rms = num(&v, &["rms_ay_difference_pct_of_peak"]);
        assert!(
            rms < 2.0,
            "{m}: RMS lateral-acceleration difference {rms:.2} %"
        );
    }
}

/// Where they differ by design: our car's rear axle is stiffer per unit of
/// load than its front (it understeers: K = 0.0019 rad/(m/s^2)), which the
/// reference's one normalised stiffness (the two axles' mean) cannot
/// represent, so for the same road-wheel angle our car turns less — by a
/// bounded amount, in the understeering direction.
#[test]
fn our_understeer_is_the_stated_difference() {
    for m in ["step-steer", "sine-steer"] {
        let d = num(&compare(m, false), &["peak_ay", "difference_pct"]);
        assert!(
            (-20.0..-5.0).contains(&d),
            "{m}: peak lateral acceleration {d:.1} %"
        );
    }
}

/// Straight braking at the delivered deceleration: the same speed and
/// distance.
#[test]
fn braking_matches_in_speed_and_distance() {
    let v = compare("braking", false);
    let (ours, reference) = (&v["end"]["ours"], &v["end"]["commonroad"]);
    let speed = (num(ours, &["speed"]) - num(reference, &["speed"])).abs();
    let distance = (num(ours, &["x"]) - num(reference, &["x"])).abs();
    assert!(speed < 0.1, "end speeds differ by {speed:.3} m/s");
    assert!(distance < 0.5, "distances differ by {distance:.3} m");
}
