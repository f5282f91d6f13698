//! The fleet's memory on a real S3 store (SeaweedFS on loopback, see
//! common/seaweed.rs): the local suite unchanged on `s3://`, several cars on
//! one passenger, concurrent writers, a car offline, the store killed
//! mid-write, and secrets that never show.

#[path = "common/memory_cases.rs"]
mod cases;
mod common;

use std::collections::HashSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, OnceLock};

use common::seaweed::{SECRET_KEY, Seaweed};
use drivetune::memory::{HashEmbedder, MemoryEntry, MemoryLocation, MemoryStore};
use drivetune::policy::Ranges;

/// One store for the tests that do not stop it (starting one takes seconds).
fn shared() -> Option<&'static Seaweed> {
    static STORE: OnceLock<Option<Seaweed>> = OnceLock::new();
    STORE.get_or_init(Seaweed::start).as_ref()
}

/// A prefix of the shared bucket no other test uses.
fn prefix(test: &str) -> String {
    format!("s3://fleet/{test}-{}", std::process::id())
}

async fn s3_store(sw: &Seaweed, uri: &str, queue: Option<&Path>) -> MemoryStore {
    let location = MemoryLocation::resolve(None, Some(&sw.config(uri)), Path::new("/unused"))
        .expect("location");
    MemoryStore::open_at(
        &location,
        Arc::new(HashEmbedder::shipped().expect("embedder")),
        queue,
    )
    .await
    .expect("store")
}

/// A `drivetune` process ("car") with its own data directory, on the store.
fn car(sw: &Seaweed, data: &Path, uri: &str) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_drivetune"));
    c.arg("--data-dir").arg(data).arg("--memory").arg(uri);
    for (k, v) in sw.env() {
        c.env(k, v);
    }
    c
}

fn run_ok(c: &mut Command) -> (String, String) {
    let out = c.output().expect("drivetune runs");
    let (o, e) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "stdout: {o}\nstderr: {e}");
    (o, e)
}

fn entries(tag: &str, n: usize) -> Vec<MemoryEntry> {
    let m = Ranges::shipped().expect("ranges").default_matrix();
    (0..n)
        .map(|i| {
            let mut e = MemoryEntry::new(&format!("{tag} trip {i}, gently please"), "fog", m, "r");
            e.created_at_ms = 1_000 + i as i64;
            e.rating = Some((i % 5 + 1) as u8);
            e
        })
        .collect()
}

fn write_jsonl(path: &Path, es: &[MemoryEntry]) {
    let text: String = es
        .iter()
        .map(|e| serde_json::to_string(e).expect("json") + "\n")
        .collect();
    std::fs::write(path, text).expect("write");
}

/// The ids `memory show --json` lists for a passenger (through a fresh car).
fn ids_on_store(sw: &Seaweed, uri: &str, user: &str) -> Vec<String> {
    let dir = tempfile::tempdir().expect("tmp");
    let (out, _) =
        run_ok(car(sw, dir.path(), uri).args(["memory", "show", "--json", "--user", user]));
    out.lines()
        .map(|l| {
            let e: MemoryEntry = serde_json::from_str(l).expect("an entry");
            e.id
        })
        .collect()
}

#[tokio::test]
async fn every_field_round_trips_on_s3() {
    let Some(sw) = shared() else { return };
    let s = s3_store(sw, &prefix("fields"), None).await;
    cases::every_field_round_trips(&s).await;
}

#[tokio::test]
async fn retrieval_on_s3_returns_the_closest_instructions_first() {
    let Some(sw) = shared() else { return };
    let s = s3_store(sw, &prefix("retrieval"), None).await;
    cases::retrieval_returns_the_closest_instructions_first(&s).await;
}

#[tokio::test]
async fn passengers_on_s3_never_see_each_other() {
    let Some(sw) = shared() else { return };
    let s = s3_store(sw, &prefix("isolation"), None).await;
    cases::passengers_never_see_each_other(&s).await;
}

#[tokio::test]
async fn complaints_on_s3_make_the_next_decision_more_conservative() {
    let Some(sw) = shared() else { return };
    let s = s3_store(sw, &prefix("complaints"), None).await;
    cases::three_complaints_make_the_next_similar_decision_more_conservative(&s).await;
}

/// A trip asked for in car A and rated in car B shapes car C's decision.
#[test]
fn a_rating_given_in_one_car_shapes_the_next_decision_in_another() {
    let Some(sw) = shared() else { return };
    let uri = prefix("cars");
    let cars: Vec<tempfile::TempDir> = (0..3).map(|_| tempfile::tempdir().expect("tmp")).collect();
    let ask = |car_dir: &Path, uri: &str, text: &str, remember: bool| {
        let mut c = car(sw, car_dir, uri);
        c.args([
            "ask",
            "--user",
            "alex",
            "--scenario",
            "left_turn",
            "--json",
            text,
        ]);
        if remember {
            c.arg("--remember");
        }
        let (out, _) = run_ok(&mut c);
        serde_json::from_str::<serde_json::Value>(&out).expect("json")
    };
    // Car A: three hurried trips.
    let ids: Vec<String> = (0..3)
        .map(|_| {
            ask(cars[0].path(), &uri, "hurry up, I'm late", true)["memory_id"]
                .as_str()
                .expect("an id")
                .to_string()
        })
        .collect();
    // Car B: the passenger rates them afterwards.
    for id in &ids {
        run_ok(car(sw, cars[1].path(), &uri).args([
            "memory",
            "rate",
            "--user",
            "alex",
            id,
            "--rating",
            "2",
            "--feedback",
            "that was too aggressive",
        ]));
    }
    // Car C: the same request, with this history, against one without it.
    let remembered = ask(cars[2].path(), &uri, "I'm late, please hurry", false);
    let fresh = ask(
        cars[2].path(),
        &prefix("cars-nobody"),
        "I'm late, please hurry",
        false,
    );
    let retrieved: Vec<&str> = remembered["retrieved"]
        .as_array()
        .expect("retrieved")
        .iter()
        .map(|r| r["entry"]["id"].as_str().expect("id"))
        .collect();
    assert_eq!(retrieved.len(), 3, "{remembered}");
    assert!(retrieved.iter().all(|id| ids.iter().any(|i| i == id)));
    assert!(
        remembered["retrieved"]
            .as_array()
            .expect("retrieved")
            .iter()
            .all(|r| r["entry"]["rating"] == 2)
    );
    let kp = |v: &serde_json::Value| v["matrix"]["kp"].as_f64().expect("kp");
    assert!(
        kp(&remembered) < kp(&fresh),
        "{} vs {}",
        remembered["matrix"],
        fresh["matrix"]
    );
}

/// Four cars append 100 trips each to one passenger at once, one commit per
/// trip, then rate some of them at once: every row lands, none twice.
#[test]
fn four_concurrent_writers_lose_nothing_and_repeat_nothing() {
    let Some(sw) = shared() else { return };
    let uri = prefix("concurrent");
    let work = tempfile::tempdir().expect("tmp");
    let mut all = Vec::new();
    let mut children = Vec::new();
    for w in 0..4 {
        let es = entries(&format!("writer {w}"), 100);
        let file = work.path().join(format!("w{w}.jsonl"));
        write_jsonl(&file, &es);
        all.extend(es);
        let data = work.path().join(format!("car{w}"));
        children.push(
            car(sw, &data, &uri)
                .args(["memory", "import", "--user", "alex", "--commit-every", "1"])
                .arg(&file)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .expect("import starts"),
        );
    }
    for c in children {
        let out = c.wait_with_output().expect("import ends");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        // Nothing may have gone to a queue: the store was up all along.
        assert!(!err.contains("wait in this car's queue"), "{err}");
    }
    let ids = ids_on_store(sw, &uri, "alex");
    let unique: HashSet<&String> = ids.iter().collect();
    assert_eq!(ids.len(), 400, "rows on the store");
    assert_eq!(unique.len(), 400, "no row twice");
    assert!(all.iter().all(|e| unique.contains(&e.id)));

    // Ratings from four cars at once, 10 each, on different trips.
    let mut raters = Vec::new();
    for w in 0..4 {
        let data = work.path().join(format!("car{w}"));
        let script: String = (0..10)
            .map(|i| {
                let id = &all[w * 100 + i].id;
                format!(
                    "'{}' --data-dir '{}' --memory '{uri}' memory rate --user alex {id} --rating 1 --feedback 'car {w}' || exit 1\n",
                    env!("CARGO_BIN_EXE_drivetune"),
                    data.display()
                )
            })
            .collect();
        let mut c = Command::new("sh");
        c.arg("-c").arg(script);
        for (k, v) in sw.env() {
            c.env(k, v);
        }
        raters.push(c.stderr(Stdio::piped()).spawn().expect("raters"));
    }
    for r in raters {
        let out = r.wait_with_output().expect("raters end");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let dir = tempfile::tempdir().expect("tmp");
    let (out, _) =
        run_ok(car(sw, dir.path(), &uri).args(["memory", "show", "--json", "--user", "alex"]));
    let back: Vec<MemoryEntry> = out
        .lines()
        .map(|l| serde_json::from_str(l).expect("entry"))
        .collect();
    assert_eq!(back.len(), 400);
    for w in 0..4 {
        for i in 0..10 {
            let id = &all[w * 100 + i].id;
            let e = back.iter().find(|e| &e.id == id).expect("rated entry");
            assert_eq!(e.rating, Some(1), "{id}");
            assert_eq!(e.feedback.as_deref(), Some(format!("car {w}").as_str()));
        }
    }
}

/// The store goes away mid-trip: the car finishes two trips, each kept in its
/// local queue; the store comes back and each arrives exactly once.
#[test]
fn a_car_offline_keeps_its_trips_and_uploads_them_once() {
    let Some(mut sw) = Seaweed::start() else {
        return;
    };
    let uri = "s3://fleet/offline".to_string();
    let data = tempfile::tempdir().expect("tmp");
    let ask = |sw: &Seaweed, text: &str| {
        let (out, err) = run_ok(car(sw, data.path(), &uri).args([
            "ask",
            "--user",
            "alex",
            "--remember",
            "--json",
            text,
        ]));
        let v: serde_json::Value = serde_json::from_str(&out).expect("json");
        (v["memory_id"].as_str().expect("id").to_string(), err)
    };
    let (first, err) = ask(&sw, "a calm ride please");
    assert!(!err.contains("out of reach"), "{err}");
    sw.kill();
    let (second, err) = ask(&sw, "I'm late, hurry");
    assert!(err.contains("1 write(s) wait in this car's queue"), "{err}");
    let (third, err) = ask(&sw, "slow down in the rain");
    assert!(err.contains("2 write(s) wait in this car's queue"), "{err}");
    sw.restart();
    let (out, _) = run_ok(car(&sw, data.path(), &uri).args(["memory", "sync"]));
    assert!(
        out.contains("alex: uploaded 2 entries (0 were there already)"),
        "{out}"
    );
    let (out, _) = run_ok(car(&sw, data.path(), &uri).args(["memory", "sync"]));
    assert!(out.contains("nothing waits"), "{out}");
    let mut ids = ids_on_store(&sw, &uri, "alex");
    ids.sort();
    let mut want = vec![first, second, third];
    want.sort();
    assert_eq!(ids, want);
}

/// The store is SIGKILLed while a car appends trip after trip: the table
/// stays readable with every entry committed before, the interrupted trip
/// and those after it wait in the queue, and one sync makes the set whole.
#[test]
fn a_store_killed_mid_append_loses_nothing() {
    let Some(mut sw) = Seaweed::start() else {
        return;
    };
    let uri = "s3://fleet/killed".to_string();
    let work = tempfile::tempdir().expect("tmp");
    let all = entries("killed", 150);
    let file = work.path().join("trips.jsonl");
    write_jsonl(&file, &all);
    let data = work.path().join("car");
    let mut child = car(&sw, &data, &uri)
        .args(["memory", "import", "--user", "alex", "--commit-every", "1"])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("import starts");
    let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
    for line in lines.by_ref() {
        if line
            .expect("line")
            .strip_prefix("imported ")
            .is_some_and(|n| n.trim() == "40")
        {
            break;
        }
    }
    sw.kill();
    let rest: Vec<String> = lines.map(|l| l.expect("line")).collect();
    assert!(child.wait().expect("import ends").success(), "{rest:?}");
    sw.restart();
    let on_store: HashSet<String> = ids_on_store(&sw, &uri, "alex").into_iter().collect();
    assert!(on_store.len() >= 40, "{} entries survived", on_store.len());
    let queue_dir = data.join("memory-queue");
    let queued: HashSet<String> = std::fs::read_dir(&queue_dir)
        .expect("a queue")
        .flat_map(|d| std::fs::read_dir(d.expect("dir").path()).expect("store dir"))
        .map(|f| f.expect("file").path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .flat_map(|p| {
            std::fs::read_to_string(p)
                .expect("queue")
                .lines()
                .map(|l| {
                    let v: serde_json::Value = serde_json::from_str(l).expect("queued write");
                    v["entry"]["id"].as_str().expect("an add").to_string()
                })
                .collect::<Vec<_>>()
        })
        .collect();
    assert!(
        !queued.is_empty(),
        "the trips after the kill wait in the queue"
    );
    for e in &all {
        assert!(
            on_store.contains(&e.id) || queued.contains(&e.id),
            "{} is neither on the store nor queued",
            e.id
        );
    }
    run_ok(car(&sw, &data, &uri).args(["memory", "sync"]));
    let ids = ids_on_store(&sw, &uri, "alex");
    let unique: HashSet<&String> = ids.iter().collect();
    assert_eq!(ids.len(), all.len(), "every trip once");
    assert_eq!(unique.len(), all.len());
}

/// Credentials reach the store and nothing else: not the errors, the log, or --help.
#[test]
fn credentials_never_show() {
    let Some(sw) = shared() else { return };
    let data = tempfile::tempdir().expect("tmp");
    let bad = data.path().join("memory.toml");
    // A store that does not answer (a closed port), credentials in the file.
    std::fs::write(
        &bad,
        format!(
            "uri = \"s3://fleet/nowhere\"\n[s3]\nendpoint = \"http://127.0.0.1:9\"\nallow_http = true\nregion = \"us-east-1\"\naccess_key_id = \"AKIA-file-key-id\"\nsecret_access_key = \"{SECRET_KEY}-file\"\n"
        ),
    )
    .expect("config");
    let out = Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .arg("--data-dir")
        .arg(data.path())
        .args(["memory", "show", "--user", "alex"])
        .env("AWS_SECRET_ACCESS_KEY", SECRET_KEY)
        .output()
        .expect("runs");
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "an unreachable store is an error here: {text}"
    );
    assert!(
        text.contains("cannot be reached") || text.contains("127.0.0.1:9"),
        "{text}"
    );
    let help = Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .args(["--help"])
        .env("AWS_SECRET_ACCESS_KEY", SECRET_KEY)
        .output()
        .expect("help");
    let log = std::fs::read_to_string(data.path().join("logs/drivetune.log")).unwrap_or_default();
    for shown in [text, String::from_utf8_lossy(&help.stdout).to_string(), log] {
        assert!(!shown.contains(SECRET_KEY), "a secret showed: {shown}");
        assert!(
            !shown.contains("AKIA-file-key-id"),
            "a key id showed: {shown}"
        );
    }
    // And the same store with the right endpoint works from the same file.
    let good = data.path().join("good.toml");
    std::fs::write(
        &good,
        format!(
            "uri = \"s3://fleet/{}\"\n[s3]\nendpoint = \"{}\"\nallow_http = true\nregion = \"us-east-1\"\naccess_key_id = \"a\"\nsecret_access_key = \"b\"\n",
            prefix("config").trim_start_matches("s3://fleet/"),
            sw.endpoint()
        ),
    )
    .expect("config");
    let out = Command::new(env!("CARGO_BIN_EXE_drivetune"))
        .arg("--data-dir")
        .arg(data.path())
        .arg("--memory-config")
        .arg(&good)
        .args(["ask", "--user", "alex", "--remember", "--json", "gently"])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _: PathBuf = good;
}
