//! The passenger memory against the real LanceDB (a temporary directory).

use std::sync::Arc;

use drivetune::memory::{Embedder, HashEmbedder, MemoryEntry, MemoryError, MemoryStore, Outcome};

#[path = "common/memory_cases.rs"]
mod cases;
use cases::entry;

async fn store(dir: &std::path::Path) -> MemoryStore {
    let embedder: Arc<dyn Embedder> = Arc::new(HashEmbedder::shipped().unwrap());
    MemoryStore::open(dir.to_str().unwrap(), embedder)
        .await
        .unwrap()
}

#[tokio::test]
async fn every_field_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    cases::every_field_round_trips(&store(dir.path()).await).await;
}

#[tokio::test]
async fn retrieval_returns_the_closest_instructions_first() {
    let dir = tempfile::tempdir().unwrap();
    cases::retrieval_returns_the_closest_instructions_first(&store(dir.path()).await).await;
}

#[tokio::test]
async fn passengers_never_see_each_other() {
    let dir = tempfile::tempdir().unwrap();
    cases::passengers_never_see_each_other(&store(dir.path()).await).await;
}

#[tokio::test]
async fn foreign_corrupted_and_mismatched_tables_are_clear_errors() {
    use arrow_array::{Int32Array, RecordBatch};
    use arrow_schema::{DataType, Field, Schema};
    let dir = tempfile::tempdir().unwrap();
    let s = store(dir.path()).await;
    // Somebody else's table under a passenger's name.
    let db = lancedb::connect(dir.path().to_str().unwrap())
        .execute()
        .await
        .unwrap();
    let schema = Arc::new(Schema::new(vec![Field::new("x", DataType::Int32, false)]));
    let b = RecordBatch::try_new(schema, vec![Arc::new(Int32Array::from(vec![1, 2]))]).unwrap();
    db.create_table("passenger_intruder", b)
        .execute()
        .await
        .unwrap();
    let e = s.entries("intruder").await.unwrap_err();
    assert!(matches!(e, MemoryError::Foreign { .. }), "{e}");
    assert!(e.to_string().contains("not a drivetune memory"), "{e}");

    // Another embedder's vectors: refused until re-embedded, then readable.
    s.add("kim", &[entry("go faster", 1), entry("slow down", 2)])
        .await
        .unwrap();
    struct Other;
    impl Embedder for Other {
        fn name(&self) -> &str {
            "other-embedder"
        }
        fn dim(&self) -> usize {
            384
        }
        fn embed(&self, t: &str) -> Result<Vec<f32>, drivetune::memory::EmbedError> {
            HashEmbedder::shipped().unwrap().embed(&t.to_uppercase())
        }
    }
    let other = MemoryStore::open(dir.path().to_str().unwrap(), Arc::new(Other))
        .await
        .unwrap();
    let e = other.entries("kim").await.unwrap_err();
    assert!(matches!(e, MemoryError::EmbedderMismatch { .. }), "{e}");
    assert!(e.to_string().contains("reembed"), "{e}");
    assert_eq!(other.reembed("kim").await.unwrap(), 2);
    assert_eq!(other.entries("kim").await.unwrap().len(), 2);

    // Damaged data files: a clear error naming the passenger, the rest intact.
    s.add("lee", &[entry("smooth please", 1)]).await.unwrap();
    let data = dir.path().join("passenger_lee.lance").join("data");
    for f in std::fs::read_dir(&data).unwrap() {
        std::fs::write(f.unwrap().path(), b"this is not a lance file").unwrap();
    }
    let e = s.entries("lee").await.unwrap_err();
    assert!(
        matches!(
            e,
            MemoryError::Corrupt { .. } | MemoryError::Database { .. }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("lee"), "{e}");
    assert_eq!(s.entries("sam").await.unwrap().len(), 0);
}

#[tokio::test]
async fn three_complaints_make_the_next_similar_decision_more_conservative() {
    let dir = tempfile::tempdir().unwrap();
    cases::three_complaints_make_the_next_similar_decision_more_conservative(
        &store(dir.path()).await,
    )
    .await;
}

/// Top-5 cosine similarities over the same vectors, in memory: the exact answer.
fn exact_top5(embedder: &dyn Embedder, texts: &[String], query: &str) -> Vec<f32> {
    let q = embedder.embed(query).unwrap();
    let mut sims: Vec<f32> = texts
        .iter()
        .map(|t| {
            let v = embedder.embed(t).unwrap();
            v.iter().zip(&q).map(|(a, b)| a * b).sum()
        })
        .collect();
    sims.sort_by(|a, b| b.total_cmp(a));
    sims.truncate(5);
    sims
}

#[tokio::test]
async fn a_large_memory_is_indexed_and_the_search_stays_exact() {
    let shipped = drivetune::memory::StoreSettings::shipped().unwrap();
    let (threshold, refresh) = (shipped.index_threshold_rows, shipped.index_refresh_rows);
    let dir = tempfile::tempdir().unwrap();
    let s = store(dir.path()).await;
    let embedder = HashEmbedder::shipped().unwrap();
    let verbs = [
        "brake",
        "accelerate",
        "merge",
        "turn",
        "overtake",
        "cruise",
        "stop",
        "steer",
    ];
    let manners = [
        "gently", "quickly", "calmly", "late", "early", "smoothly", "firmly",
    ];
    let places = [
        "in the rain",
        "at night",
        "on the highway",
        "near the school",
        "in fog",
    ];
    let mut texts: Vec<String> = (0..threshold)
        .map(|i| {
            format!(
                "{} {} {} number {i}",
                verbs[i % verbs.len()],
                manners[(i / 8) % manners.len()],
                places[(i / 56) % places.len()]
            )
        })
        .collect();
    let mut entries: Vec<MemoryEntry> = texts
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let mut e = entry(t, i as i64);
            e.scenario = Some(
                if i % 2 == 0 {
                    "left_turn"
                } else {
                    "acceleration"
                }
                .into(),
            );
            e
        })
        .collect();
    let last = entries.pop().unwrap();
    s.add("big", &entries).await.unwrap();
    assert_eq!(
        s.index_coverage("big").await.unwrap(),
        None,
        "flat below the threshold"
    );
    s.add("big", &[last]).await.unwrap();
    assert_eq!(
        s.index_coverage("big").await.unwrap(),
        Some((threshold, 0)),
        "indexed at the threshold"
    );

    // Exact: the similarities LanceDB returns through the index are the
    // brute-force top five, query after query.
    for q in [
        "brake gently in the rain",
        "overtake quickly at night",
        "stop firmly near the school",
        "merge early",
    ] {
        let got: Vec<f32> = s
            .retrieve("big", q, None, 5)
            .await
            .unwrap()
            .iter()
            .map(|r| r.similarity)
            .collect();
        let want = exact_top5(&embedder, &texts, q);
        assert_eq!(got.len(), 5);
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4, "{q}: {got:?} vs exact {want:?}");
        }
    }
    // The scenario filter still holds under the index.
    let filtered = s
        .retrieve("big", "turn calmly", Some("acceleration"), 5)
        .await
        .unwrap();
    assert_eq!(filtered.len(), 5);
    assert!(
        filtered
            .iter()
            .all(|r| r.entry.scenario.as_deref() == Some("acceleration"))
    );

    // Rows added after the index are found at once (scanned next to it)...
    let fresh: Vec<MemoryEntry> = (0..10)
        .map(|i| {
            entry(
                &format!("zebra crossing ahead, creep past it {i}"),
                10_000 + i,
            )
        })
        .collect();
    texts.extend(fresh.iter().map(|e| e.instruction.clone()));
    s.add("big", &fresh).await.unwrap();
    assert_eq!(
        s.index_coverage("big").await.unwrap(),
        Some((threshold, 10))
    );
    let top = s
        .retrieve("big", "zebra crossing ahead", None, 3)
        .await
        .unwrap();
    assert!(
        top.iter()
            .all(|r| r.entry.instruction.starts_with("zebra crossing")),
        "{top:?}"
    );
    // ...and folded into it once enough of them wait outside.
    let more: Vec<MemoryEntry> = (0..refresh)
        .map(|i| entry(&format!("park behind the blue van {i}"), 20_000 + i as i64))
        .collect();
    s.add("big", &more).await.unwrap();
    let (indexed, unindexed) = s.index_coverage("big").await.unwrap().unwrap();
    assert_eq!((indexed, unindexed), (threshold + 10 + refresh, 0));
    // A forgotten row is gone from the indexed search too.
    let gone = top[0].entry.id.clone();
    s.forget("big", Some(&gone)).await.unwrap();
    let again = s
        .retrieve("big", "zebra crossing ahead", None, 10)
        .await
        .unwrap();
    assert!(again.iter().all(|r| r.entry.id != gone));
    assert_eq!(s.count("big").await.unwrap(), threshold + 10 + refresh - 1);
}

/// `retrieve` keeps the rows it has read; what was written since — by this
/// store, or by another process on the same database — must still show.
#[tokio::test]
async fn retrieval_sees_every_later_write_through_its_row_cache() {
    let dir = tempfile::tempdir().unwrap();
    let car = store(dir.path()).await;
    let hurry = entry("hurry, I'm going to be late", 1);
    let gentle = entry("I feel sick, please drive gently", 2);
    car.add("ana", &[hurry.clone(), gentle.clone()])
        .await
        .unwrap();
    // Reading the whole memory (the screen's memory view does) fills the cache.
    let fresh = store(dir.path()).await;
    assert_eq!(fresh.cached_entries("ana"), 0);
    assert_eq!(fresh.entries("ana").await.unwrap().len(), 2);
    assert_eq!(fresh.cached_entries("ana"), 2);
    let first = car.retrieve("ana", "I'm late", None, 1).await.unwrap();
    assert_eq!(first[0].entry, hurry);
    assert_eq!(car.cached_entries("ana"), 1);

    // This store's own rating shows at once.
    let rated = Outcome {
        rating: Some(2),
        feedback: Some("too harsh".into()),
        ..Outcome::default()
    };
    car.record_outcome("ana", &hurry.id, &rated).await.unwrap();
    let got = car.retrieve("ana", "I'm late", None, 1).await.unwrap();
    assert_eq!(got[0].entry.rating, Some(2));
    assert_eq!(got[0].entry.feedback.as_deref(), Some("too harsh"));
    assert_eq!(
        car.get("ana", &hurry.id).await.unwrap().unwrap(),
        got[0].entry
    );

    // Another process (a second store on the same directory) rates the trip
    // again and adds an entry; within the consistency interval (1 s) the car
    // sees both.
    let phone = store(dir.path()).await;
    let again = Outcome {
        rating: Some(5),
        feedback: Some("perfect".into()),
        takeover: true,
        ..Outcome::default()
    };
    phone
        .record_outcome("ana", &hurry.id, &again)
        .await
        .unwrap();
    let late = entry("I'm so late, hurry", 3);
    phone.add("ana", std::slice::from_ref(&late)).await.unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(1_200)).await;
    let got = car
        .retrieve("ana", "I'm late, hurry", None, 3)
        .await
        .unwrap();
    let seen = got.iter().find(|r| r.entry.id == hurry.id).unwrap();
    assert_eq!(seen.entry.rating, Some(5));
    assert_eq!(seen.entry.feedback.as_deref(), Some("perfect"));
    assert!(seen.entry.takeover);
    assert!(got.iter().any(|r| r.entry == late));

    // A forgotten entry is never served from the cache.
    car.forget("ana", Some(&hurry.id)).await.unwrap();
    let got = car
        .retrieve("ana", "I'm late, hurry", None, 3)
        .await
        .unwrap();
    assert!(got.iter().all(|r| r.entry.id != hurry.id));
    assert_eq!(got.len(), 2);
}

/// A table whose `vector_idx` is of another kind (an earlier drivetune built
/// IVF-PQ with L2 distance past 10 000 rows: approximate) gets the exact
/// IVF-flat cosine index back on the next write.
#[tokio::test]
async fn an_index_of_another_kind_is_rebuilt_as_ours() {
    use drivetune::memory::VECTOR_INDEX;
    let threshold = drivetune::memory::StoreSettings::shipped()
        .unwrap()
        .index_threshold_rows;
    use lancedb::DistanceType;
    use lancedb::index::{Index, IndexType, vector::IvfPqIndexBuilder};
    let dir = tempfile::tempdir().unwrap();
    let uri = dir.path().to_str().unwrap().to_string();
    let s = store(dir.path()).await;
    let entries: Vec<MemoryEntry> = (0..threshold)
        .map(|i| entry(&format!("brake gently near school {i}"), i as i64))
        .collect();
    s.add("old", &entries).await.unwrap();

    let db = lancedb::connect(&uri).execute().await.unwrap();
    let t = db.open_table("passenger_old").execute().await.unwrap();
    let pq = IvfPqIndexBuilder::default()
        .distance_type(DistanceType::L2)
        .num_partitions(2)
        .num_sub_vectors(16);
    t.create_index(&["vector"], Index::IvfPq(pq))
        .name(VECTOR_INDEX.to_string())
        .replace(true)
        .execute()
        .await
        .unwrap();
    let kind = |t: lancedb::Table| async move {
        let st = t.index_stats(VECTOR_INDEX).await.unwrap().unwrap();
        (st.index_type, st.distance_type)
    };
    assert_eq!(
        kind(t.clone()).await,
        (IndexType::IvfPq, Some(DistanceType::L2))
    );

    let later = store(dir.path()).await;
    later
        .add("old", &[entry("hurry, I'm going to be late", 5_000)])
        .await
        .unwrap();
    t.checkout_latest().await.unwrap();
    assert_eq!(
        kind(t).await,
        (IndexType::IvfFlat, Some(DistanceType::Cosine))
    );
    let got = later
        .retrieve("old", "I'm going to be late, hurry", None, 1)
        .await
        .unwrap();
    assert_eq!(got[0].entry.instruction, "hurry, I'm going to be late");
}

/// Files of a passenger's table on disk: data files and version manifests.
fn table_files(dir: &std::path::Path, user: &str) -> (usize, usize) {
    let table = dir.join(format!("passenger_{user}.lance"));
    let count = |sub: &str| {
        std::fs::read_dir(table.join(sub))
            .map(|rd| rd.count())
            .unwrap_or(0)
    };
    (count("data"), count("_versions"))
}

/// One append per trip piles up a data file and a version each; the
/// compaction schedule keeps both bounded, and the search exact.
#[tokio::test]
async fn housekeeping_keeps_a_table_of_500_trips_small() {
    use drivetune::memory::StoreSettings;
    let trips = 500;
    let mut files = Vec::new();
    for every in [0, 50] {
        let dir = tempfile::tempdir().unwrap();
        let s = store(dir.path()).await.with_settings(StoreSettings {
            compact_every_versions: every,
            // No other reader here: old versions may go at once.
            keep_versions_s: 0,
            ..StoreSettings::shipped().unwrap()
        });
        for i in 0..trips {
            s.add("pat", &[entry(&format!("trip number {i} was fine"), i)])
                .await
                .unwrap();
        }
        assert_eq!(s.count("pat").await.unwrap(), trips as usize);
        let top = s
            .retrieve("pat", "trip number 123 was fine", None, 1)
            .await
            .unwrap();
        assert_eq!(top[0].entry.instruction, "trip number 123 was fine");
        files.push(table_files(dir.path(), "pat"));
        // `memory compact` on demand brings it to one data file.
        let c = s.compact("pat", std::time::Duration::ZERO).await.unwrap();
        assert!(c.fragments_added <= 1, "{c:?}");
        assert_eq!(s.count("pat").await.unwrap(), trips as usize);
    }
    let (never, scheduled) = (files[0], files[1]);
    assert!(never.0 >= trips as usize, "no schedule: {never:?}");
    // At most one compaction interval of small files, and as many versions.
    assert!(scheduled.0 <= 51, "scheduled: {scheduled:?}");
    assert!(scheduled.1 <= 52, "scheduled: {scheduled:?}");
}
