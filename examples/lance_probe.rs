//! Where a passenger-memory query's time goes in LanceDB: the store's
//! `retrieve` with its rows cached and for a store that has not read them
//! yet, the bare top-5 search with one column, some and all, and the same
//! search flat (index dropped). The table is indexed from
//! `index_threshold_rows` (assets/memory/store.toml).
//! `cargo run --release --example lance_probe -- 10000`
//! The figures behind assets/memory/store.toml come from this.

use std::sync::Arc;
use std::time::Instant;

use drivetune::memory::{Embedder, HashEmbedder, MemoryEntry, MemoryStore, VECTOR_INDEX};
use drivetune::policy::Ranges;
use futures::TryStreamExt;
use lancedb::DistanceType;
use lancedb::query::{ExecutableQuery, QueryBase, Select};

const WORDS: [&str; 10] = [
    "hurry", "gently", "late", "sick", "turn", "rain", "faster", "slow", "smooth", "night",
];

fn percentiles(mut ms: Vec<f64>) -> (f64, f64) {
    ms.sort_by(|a, b| a.total_cmp(b));
    (ms[ms.len() / 2], ms[ms.len() * 99 / 100])
}

fn table_columns(rt: &tokio::runtime::Runtime, t: &lancedb::Table) -> anyhow::Result<Vec<String>> {
    let schema = rt.block_on(t.schema())?;
    Ok(schema.fields().iter().map(|f| f.name().clone()).collect())
}

fn main() -> anyhow::Result<()> {
    let rows: usize = match std::env::args().nth(1) {
        Some(n) => n.parse()?,
        None => 10_000,
    };
    let rt = tokio::runtime::Runtime::new()?;
    let dir = tempfile::tempdir()?;
    let uri = dir.path().to_string_lossy().to_string();
    let embedder = Arc::new(HashEmbedder::shipped()?);
    let store = rt.block_on(MemoryStore::open(&uri, embedder.clone()))?;
    let matrix = Ranges::shipped()?.default_matrix();
    let entries: Vec<MemoryEntry> = (0..rows)
        .map(|i| {
            let w = |k: usize| WORDS[(i / k) % WORDS.len()];
            MemoryEntry::new(
                &format!("{} {} {} trip {i}", w(1), w(10), w(100)),
                "sunny",
                matrix,
                "",
            )
        })
        .collect();
    rt.block_on(store.add("probe", &entries))?;
    let queries: Vec<String> = (0..300)
        .map(|i| format!("{} {}", WORDS[i % 10], WORDS[(i / 3) % 10]))
        .collect();
    let vectors: Vec<Vec<f32>> = queries
        .iter()
        .map(|q| embedder.embed(q))
        .collect::<Result<_, _>>()?;

    let time = |name: &str, f: &dyn Fn(usize) -> anyhow::Result<usize>| -> anyhow::Result<()> {
        // Warm up on every query: the store's row cache then holds their rows.
        for i in 0..queries.len() {
            f(i)?;
        }
        let mut ms = Vec::new();
        for i in 0..queries.len() {
            let t = Instant::now();
            std::hint::black_box(f(i)?);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        // PROBE_TAIL: which queries were slowest (a run of neighbours is the
        // machine or a background refresh, the same query each time is the search).
        if std::env::var_os("PROBE_TAIL").is_some() {
            let mut idx: Vec<usize> = (0..ms.len()).collect();
            idx.sort_by(|a, b| ms[*b].total_cmp(&ms[*a]));
            let tail: Vec<String> = idx[..8]
                .iter()
                .map(|&i| format!("q{i}:{:.1}", ms[i]))
                .collect();
            println!("   slowest: {}", tail.join(" "));
        }
        let (p50, p99) = percentiles(ms);
        println!("{rows} rows, {name:34} p50 {p50:.2} ms  p99 {p99:.2} ms");
        Ok(())
    };
    let db = rt.block_on(lancedb::connect(&uri).execute())?;
    let table = rt.block_on(db.open_table("passenger_probe").execute())?;
    // Every partition probed, as the store does.
    let knn = |i: usize, columns: Option<&[&str]>| -> anyhow::Result<usize> {
        let mut q = table
            .query()
            .nearest_to(vectors[i].as_slice())?
            .distance_type(DistanceType::Cosine)
            .limit(5)
            .minimum_nprobes(1 << 20)?;
        if let Some(c) = columns {
            q = q.select(Select::columns(c));
        }
        let batches: Vec<arrow_array::RecordBatch> =
            rt.block_on(async { q.execute().await?.try_collect().await })?;
        Ok(batches.iter().map(|b| b.num_rows()).sum())
    };
    let indexed = rt.block_on(store.index_coverage("probe"))?.is_some();
    let kind = if indexed { "indexed" } else { "flat" };
    time(&format!("store.retrieve ({kind})"), &|i| {
        Ok(rt
            .block_on(store.retrieve("probe", &queries[i], None, 5))?
            .len())
    })?;
    // Cold: the first search of a store whose row cache is empty (a fresh
    // process; a commit by anyone else empties it too). Opening the table is
    // left out of the time.
    let mut cold = Vec::new();
    for q in queries.iter().take(50) {
        let fresh = rt.block_on(MemoryStore::open(&uri, embedder.clone()))?;
        rt.block_on(fresh.count("probe"))?;
        let t = Instant::now();
        std::hint::black_box(rt.block_on(fresh.retrieve("probe", q, None, 5))?);
        cold.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let (p50, p99) = percentiles(cold);
    println!(
        "{rows} rows, {:34} p50 {p50:.2} ms  p99 {p99:.2} ms",
        "store.retrieve, first of a store"
    );
    time(&format!("top-5, id column only ({kind})"), &|i| {
        knn(i, Some(&["id"]))
    })?;
    let no_vector: Vec<String> = table_columns(&rt, &table)?
        .into_iter()
        .filter(|c| c != "vector")
        .collect();
    let no_vector: Vec<&str> = no_vector.iter().map(String::as_str).collect();
    time(&format!("top-5, all but vector ({kind})"), &|i| {
        knn(i, Some(&no_vector))
    })?;
    time(&format!("top-5, every column ({kind})"), &|i| knn(i, None))?;
    // What each column adds to the take of five rows.
    for n in [2usize, 5, 10, 14] {
        let cols = &no_vector[..n.min(no_vector.len())];
        time(&format!("top-5, first {n} columns"), &|i| {
            knn(i, Some(cols))
        })?;
    }
    // The flat searches take a while at 10 000 rows; PROBE_INDEXED_ONLY skips them.
    if std::env::var_os("PROBE_INDEXED_ONLY").is_some() {
        return Ok(());
    }
    if indexed {
        rt.block_on(table.drop_index(VECTOR_INDEX))?;
        time("top-5, every column (flat)", &|i| knn(i, None))?;
        time("top-5, id column only (flat)", &|i| knn(i, Some(&["id"])))?;
    }
    Ok(())
}
