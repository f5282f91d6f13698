//! The memory through the `drivetune` binary: export/import, and a process
//! killed in the middle of writing.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;

use drivetune::memory::{HashEmbedder, MemoryEntry, MemoryStore};
use drivetune::policy::Ranges;

fn entries(n: usize) -> Vec<MemoryEntry> {
    let m = Ranges::shipped().unwrap().default_matrix();
    (0..n)
        .map(|i| {
            let mut e = MemoryEntry::new(&format!("instruction number {i}, please"), "fog", m, "r");
            e.created_at_ms = 1_000 + i as i64;
            e.id = format!("{:024x}", i + 1);
            e.rating = Some((i % 5 + 1) as u8);
            e
        })
        .collect()
}

fn jsonl(es: &[MemoryEntry]) -> String {
    es.iter()
        .map(|e| serde_json::to_string(e).unwrap() + "\n")
        .collect()
}

#[test]
fn a_write_killed_midway_leaves_every_earlier_entry_intact() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("many.jsonl");
    let all = entries(400);
    std::fs::write(&file, jsonl(&all)).unwrap();
    let mem = dir.path().join("mem");
    let mut child = Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .arg("--data-dir")
        .arg(dir.path())
        .arg("--memory")
        .arg(&mem)
        .args([
            "memory",
            "import",
            "--user",
            "victim",
            "--commit-every",
            "1",
        ])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut committed = 0usize;
    for line in BufReader::new(child.stderr.take().unwrap()).lines() {
        let line = line.unwrap();
        if let Some(n) = line.strip_prefix("imported ") {
            committed = n.trim().parse().unwrap();
            if committed >= 25 {
                break;
            }
        }
    }
    child.kill().unwrap(); // SIGKILL, possibly in the middle of the next commit
    child.wait().unwrap();
    assert!(committed >= 25);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let store = rt
        .block_on(MemoryStore::open(
            mem.to_str().unwrap(),
            Arc::new(HashEmbedder::shipped().unwrap()),
        ))
        .unwrap();
    let back = rt.block_on(store.entries("victim")).unwrap();
    assert!(back.len() >= committed, "{} < {committed}", back.len());
    assert!(back.len() < all.len(), "the kill came before the end");
    assert_eq!(
        back,
        all[..back.len()].to_vec(),
        "every entry intact, in order"
    );
    // And the table still takes writes.
    rt.block_on(store.add("victim", &entries(401)[400..]))
        .unwrap();
}

#[test]
fn export_then_import_round_trips_and_forget_forgets() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("in.jsonl");
    let es = entries(5);
    std::fs::write(&file, jsonl(&es)).unwrap();
    let run = |args: &[&str]| {
        let out = crate::common::drivetune("memcli")
            .arg("--memory")
            .arg(dir.path().join("mem"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    run(&["memory", "import", "--user", "pat", file.to_str().unwrap()]);
    let exported = run(&["memory", "export", "--user", "pat"]);
    assert_eq!(exported, jsonl(&es));
    let listed = run(&["memory", "list", "--user", "pat"]);
    assert_eq!(listed.lines().count(), 5);
    assert!(
        listed
            .lines()
            .next()
            .unwrap()
            .contains("instruction number 4"),
        "newest first"
    );
    run(&["memory", "forget", "--user", "pat", &es[0].id]);
    assert_eq!(run(&["memory", "list", "--user", "pat"]).lines().count(), 4);
    // A bad line imports nothing and says where it is.
    std::fs::write(&file, format!("{}{{not json\n", jsonl(&entries(2)))).unwrap();
    let out = crate::common::drivetune("memcli")
        .arg("--memory")
        .arg(dir.path().join("mem"))
        .args(["memory", "import", "--user", "pat"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 3"));
    assert_eq!(run(&["memory", "list", "--user", "pat"]).lines().count(), 4);
}
