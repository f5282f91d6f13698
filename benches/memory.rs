//! The passenger memory on LanceDB with the built-in embedder: inserting one
//! entry, and top-5 retrieval (embedding the query included) over 1 000 and
//! 10 000 rows (both past the store's `index_threshold_rows`, so through the vector
//! index), against a brute-force scan of the same vectors in memory.
//! The store keeps rows it has read (its row cache), so criterion's loop
//! measures searches whose rows are cached; with `--bench` the p50/p99 of
//! the same 300 queries through a store that has not read them yet are
//! printed too.
//! With `--bench`, also prints p50/p99 over 300 queries and writes the
//! vectors to target/memory_bench/ for `benches/chroma_retrieval.py`.

mod common;

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};

use drivetune::memory::{Embedder, HashEmbedder, MemoryEntry, MemoryStore};
use drivetune::policy::Ranges;
use drivetune::sim::Rng;

const WORDS: [&[&str]; 4] = [
    &[
        "please",
        "could you",
        "I want to",
        "let's",
        "can we",
        "now",
        "just",
    ],
    &[
        "drive",
        "go",
        "brake",
        "turn",
        "accelerate",
        "merge",
        "slow down",
        "speed up",
        "steer",
    ],
    &[
        "gently", "faster", "slowly", "smoothly", "harder", "earlier", "later", "calmly", "quickly",
    ],
    &[
        "in the rain",
        "on the highway",
        "at night",
        "in the turn",
        "I'm late",
        "I feel sick",
        "for the kids",
        "in fog",
        "on ice",
        "near the cyclists",
    ],
];

fn sentences(n: usize, seed: u64) -> Vec<String> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|i| {
            let pick = |rng: &mut Rng, w: &[&str]| {
                w[(rng.uniform() * w.len() as f64) as usize % w.len()].to_string()
            };
            let parts: Vec<String> = WORDS.iter().map(|w| pick(&mut rng, w)).collect();
            format!("{} (trip {i})", parts.join(" "))
        })
        .collect()
}

fn entries(texts: &[String]) -> Vec<MemoryEntry> {
    let m = Ranges::shipped().unwrap().default_matrix();
    texts
        .iter()
        .map(|t| MemoryEntry::new(t, "sunny", m, ""))
        .collect()
}

/// Top-5 by cosine over normalised vectors held in memory: the exact answer.
fn brute_force(rows: &[Vec<f32>], q: &[f32]) -> [usize; 5] {
    let mut best = [(f32::MIN, 0usize); 5];
    for (i, r) in rows.iter().enumerate() {
        let s: f32 = r.iter().zip(q).map(|(a, b)| a * b).sum();
        if s > best[4].0 {
            best[4] = (s, i);
            best.sort_by(|a, b| b.0.total_cmp(&a.0));
        }
    }
    best.map(|(_, i)| i)
}

/// p50 and p99 (nearest rank, as every report of the project).
fn percentiles(ms: Vec<f64>) -> (f64, f64) {
    let at = |q| drivetune::domain::percentile(&ms, q).unwrap_or(f64::NAN);
    (at(0.5), at(0.99))
}

/// Milliseconds each query takes through `f`, in order.
fn per_query_ms(queries: &[String], mut f: impl FnMut(&str)) -> Vec<f64> {
    queries
        .iter()
        .map(|q| {
            let t = Instant::now();
            f(q);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect()
}

fn write_f32(path: &std::path::Path, rows: &[Vec<f32>]) {
    let bytes: Vec<u8> = rows
        .iter()
        .flatten()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    std::fs::write(path, bytes).unwrap();
}

fn memory(c: &mut Criterion) {
    let full = common::measuring();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let embedder = Arc::new(HashEmbedder::shipped().unwrap());
    let store = rt
        .block_on(MemoryStore::open(
            dir.path().to_str().unwrap(),
            embedder.clone(),
        ))
        .unwrap();
    let queries = sentences(300, 99);
    let query_vecs: Vec<Vec<f32>> = queries.iter().map(|q| embedder.embed(q).unwrap()).collect();
    let out_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/memory_bench");
    if full {
        std::fs::create_dir_all(&out_dir).unwrap();
        write_f32(&out_dir.join("queries.f32"), &query_vecs);
    }
    for n in [1_000usize, 10_000] {
        let user = format!("bench{n}");
        let texts = sentences(n, n as u64);
        rt.block_on(store.add(&user, &entries(&texts))).unwrap();
        let rows: Vec<Vec<f32>> = texts.iter().map(|t| embedder.embed(t).unwrap()).collect();
        let mut qi = 0usize;
        c.bench_function(&format!("memory_top5_lancedb_{n}"), |b| {
            b.iter(|| {
                qi = (qi + 1) % queries.len();
                black_box(
                    rt.block_on(store.retrieve(&user, &queries[qi], None, 5))
                        .unwrap(),
                )
            })
        });
        c.bench_function(&format!("memory_top5_bruteforce_{n}"), |b| {
            b.iter(|| {
                qi = (qi + 1) % queries.len();
                let q = embedder.embed(&queries[qi]).unwrap();
                black_box(brute_force(&rows, &q))
            })
        });
        if full {
            // One untimed pass first: the brute-force loop just before has
            // pushed LanceDB's index out of the CPU caches, and its first few
            // queries would otherwise measure that (up to ~6 ms at 10 000
            // rows), not the search.
            for q in &queries {
                black_box(rt.block_on(store.retrieve(&user, q, None, 5)).unwrap());
            }
            let lance = per_query_ms(&queries, |q| {
                black_box(rt.block_on(store.retrieve(&user, q, None, 5)).unwrap());
            });
            // The same queries through a second store whose row cache starts
            // empty (its index cache warmed by one search): each search then
            // also takes its rows from LanceDB, as a process does the first
            // time it meets them.
            let cold_store = rt
                .block_on(MemoryStore::open(
                    dir.path().to_str().unwrap(),
                    embedder.clone(),
                ))
                .unwrap();
            rt.block_on(cold_store.retrieve(&user, "warm up", None, 5))
                .unwrap();
            let uncached = per_query_ms(&queries, |q| {
                black_box(rt.block_on(cold_store.retrieve(&user, q, None, 5)).unwrap());
            });
            let brute = per_query_ms(&queries, |q| {
                let v = embedder.embed(q).unwrap();
                black_box(brute_force(&rows, &v));
            });
            // Same answers: flat or through the index, every partition is
            // probed, so the best similarity equals the brute-force one (ties
            // between equal sentences may pick another row).
            let agree = queries
                .iter()
                .zip(&query_vecs)
                .filter(|(q, v)| {
                    let got = rt.block_on(store.retrieve(&user, q, None, 5)).unwrap();
                    let best = &rows[brute_force(&rows, v)[0]];
                    let exact: f32 = best.iter().zip(v.iter()).map(|(a, b)| a * b).sum();
                    got.first()
                        .is_some_and(|r| (r.similarity - exact).abs() < 1e-4)
                })
                .count();
            let (lp50, lp99) = percentiles(lance);
            let (bp50, bp99) = percentiles(brute);
            let (up50, up99) = percentiles(uncached);
            println!(
                "top-5 over {n} rows, {} queries: LanceDB p50 {lp50:.3} ms p99 {lp99:.3} ms (rows not yet cached: p50 {up50:.3} ms p99 {up99:.3} ms); brute force p50 {bp50:.3} ms p99 {bp99:.3} ms; best similarity exact {agree}/{}",
                queries.len(),
                queries.len()
            );
            write_f32(&out_dir.join(format!("rows_{n}.f32")), &rows);
        }
    }
    let insert_user = "bench_insert";
    rt.block_on(store.add(insert_user, &entries(&sentences(1_000, 5))))
        .unwrap();
    let one = sentences(1, 6);
    c.bench_function("memory_insert_one", |b| {
        b.iter(|| rt.block_on(store.add(insert_user, &entries(&one))).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = memory
}
criterion_main!(benches);
