//! The DBC codec agrees bit-exactly with cantools, and python-can reads our
//! candump logs (scripts/can_reference_check.py; `.ci/run` installs both).

use std::process::Command;

#[test]
fn codec_agrees_with_cantools_and_python_can() {
    let root = env!("CARGO_MANIFEST_DIR");
    let probe = Command::new("python3")
        .args(["-c", "import cantools, can"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        _ => panic!(
            "python3 with cantools and python-can is needed for this test: pip install cantools==45.1.0 python-can==4.6.1 (.ci/run does)"
        ),
    }
    let out = Command::new("python3")
        .arg(format!("{root}/scripts/can_reference_check.py"))
        .arg(env!("CARGO_BIN_EXE_drivetune"))
        .arg(format!("{root}/assets/can/drivetune_dbw.dbc"))
        .arg("200")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    let n = drivetune::can::Dbc::shipped().unwrap().messages().len();
    assert!(
        stdout.contains(&format!("agree with drivetune on {} frames", 200 * n)),
        "{stdout}"
    );
}
