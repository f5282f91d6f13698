//! The memory with the real sentence-embedding model (all-MiniLM-L6-v2 GGUF
//! through llama.cpp). Needs `python3 scripts/fetch_models.py minilm`; CI
//! fetches it and sets DRIVETUNE_REQUIRE_MODELS=1, so there a missing model
//! fails instead of skipping.

use std::sync::Arc;

use drivetune::memory::{Embedder, MemoryEntry, MemoryStore, MiniLmEmbedder, cosine};
use drivetune::policy::Ranges;

fn minilm() -> Option<MiniLmEmbedder> {
    let path = crate::common::fetched_model("all-MiniLM-L6-v2.gguf", "minilm")?;
    Some(MiniLmEmbedder::open(&path).expect("the fetched MiniLM loads"))
}

#[test]
fn minilm_embeds_meaning() {
    let Some(e) = minilm() else { return };
    assert_eq!(e.dim(), 384);
    let icy = e.embed("icy road").unwrap();
    let fog = e.embed("fog on highway").unwrap();
    let pizza = e.embed("pizza").unwrap();
    let (a, b) = (cosine(&icy, &fog), cosine(&icy, &pizza));
    eprintln!("cos(icy road, fog on highway) = {a:.3}, cos(icy road, pizza) = {b:.3}");
    // An independent numpy forward pass of the original safetensors
    // (scripts/minilm_reference.py) gives 0.5370 and 0.2656. (MODELS.md says
    // about 0.46 and 0.09; neither the reference nor llama.cpp reproduces
    // that, so we check against the reference.)
    assert!((a - 0.537).abs() < 0.01, "{a}");
    assert!((b - 0.266).abs() < 0.01, "{b}");
    assert!(a > b + 0.2);
    assert_eq!(icy, e.embed("icy road").unwrap(), "deterministic");
    // A very long input is cut at BERT's 512 positions, not an error.
    assert_eq!(e.embed(&"slow down ".repeat(400)).unwrap().len(), 384);
}

#[tokio::test]
async fn minilm_retrieval_in_lancedb_puts_the_same_meaning_first() {
    let Some(e) = minilm() else { return };
    let dir = tempfile::tempdir().unwrap();
    let store = MemoryStore::open(dir.path().to_str().unwrap(), Arc::new(e))
        .await
        .unwrap();
    let m = Ranges::shipped().unwrap().default_matrix();
    let entries: Vec<_> = [
        "the turn was too sharp",
        "hurry, I'm going to be late",
        "the music is too loud",
    ]
    .iter()
    .enumerate()
    .map(|(i, t)| {
        let mut x = MemoryEntry::new(t, "sunny", m, "");
        x.created_at_ms = i as i64;
        x
    })
    .collect();
    store.add("demo", &entries).await.unwrap();
    let got = store
        .retrieve("demo", "I'm late for work", None, 3)
        .await
        .unwrap();
    let order: Vec<_> = got.iter().map(|r| r.entry.instruction.as_str()).collect();
    eprintln!("{:?}", got.iter().map(|r| r.similarity).collect::<Vec<_>>());
    let late = order
        .iter()
        .position(|t| *t == "hurry, I'm going to be late")
        .unwrap();
    let turn = order
        .iter()
        .position(|t| *t == "the turn was too sharp")
        .unwrap();
    assert!(late < turn, "{order:?}");
    assert_eq!(late, 0, "{order:?}");
}
