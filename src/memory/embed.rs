//! Sentence embedders behind one trait: the built-in hashed n-gram embedder
//! (no files) and all-MiniLM-L6-v2 through llama.cpp when its GGUF is present.

use serde::Deserialize;
use thiserror::Error;

use crate::assets::{self, AssetError};

#[derive(Debug, Error)]
pub enum EmbedError {
    #[error(
        "embedding model file {path} is missing; `python3 scripts/fetch_models.py minilm` (or scripts/setup.sh) downloads and converts it"
    )]
    MissingModel { path: String },
    #[error("embedding model {path}: {why}")]
    Model { path: String, why: String },
    #[error("embedding failed: {0}")]
    Failed(String),
}

pub trait Embedder: Send + Sync {
    /// Stored with the table: vectors of different embedders never mix.
    fn name(&self) -> &str;
    fn dim(&self) -> usize;
    /// An L2-normalised vector of `dim()` values.
    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError>;
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct HashConfig {
    dim: usize,
    word_weight: f32,
    bigram_weight: f32,
    trigram_weight: f32,
    stopwords: Vec<String>,
}

/// Hashed word unigrams, word bigrams and character trigrams, signed feature
/// hashing into `dim` buckets, L2-normalised. Deterministic across machines
/// and versions (FNV-1a, not the std hasher, whose seed varies).
#[derive(Debug, Clone)]
pub struct HashEmbedder {
    cfg: HashConfig,
    name: String,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Lower-case words of letters, digits and apostrophes.
pub fn words(text: &str) -> Vec<String> {
    text.to_lowercase()
        .split(|c: char| !(c.is_alphanumeric() || c == '\'' || c == '’'))
        .map(|w| w.replace('’', "'").trim_matches('\'').to_string())
        .filter(|w| !w.is_empty())
        .collect()
}

impl HashEmbedder {
    pub fn shipped() -> Result<HashEmbedder, AssetError> {
        let cfg: HashConfig = assets::parse_toml(assets::EMBEDDER)?;
        if cfg.dim < 16 {
            return Err(AssetError::Invalid {
                path: assets::EMBEDDER.0.into(),
                message: format!("dim {} is too small", cfg.dim),
            });
        }
        Ok(HashEmbedder {
            name: format!("hashed-ngrams-v1-{}", cfg.dim),
            cfg,
        })
    }

    fn add(&self, v: &mut [f32], feature: &str, weight: f32) {
        let h = fnv1a(feature.as_bytes());
        let i = (h % self.cfg.dim as u64) as usize;
        v[i] += if h >> 63 == 0 { weight } else { -weight };
    }
}

impl Embedder for HashEmbedder {
    fn name(&self) -> &str {
        &self.name
    }

    fn dim(&self) -> usize {
        self.cfg.dim
    }

    fn embed(&self, text: &str) -> Result<Vec<f32>, EmbedError> {
        let mut v = vec![0f32; self.cfg.dim];
        let content: Vec<String> = words(text)
            .into_iter()
            .filter(|w| !self.cfg.stopwords.iter().any(|s| s == w))
            .collect();
        for w in &content {
            self.add(&mut v, &format!("w:{w}"), self.cfg.word_weight);
            let padded: Vec<char> = format!(" {w} ").chars().collect();
            for t in padded.windows(3) {
                let tri: String = t.iter().collect();
                self.add(&mut v, &format!("c:{tri}"), self.cfg.trigram_weight);
            }
        }
        for pair in content.windows(2) {
            self.add(
                &mut v,
                &format!("b:{} {}", pair[0], pair[1]),
                self.cfg.bigram_weight,
            );
        }
        normalise(&mut v);
        Ok(v)
    }
}

/// L2-normalises in place; a zero vector (nothing to say) stays zero.
pub(crate) fn normalise(v: &mut [f32]) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        v.iter_mut().for_each(|x| *x /= n);
    }
}

pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashed_embedding_is_normalised_deterministic_and_meaningful() {
        let e = HashEmbedder::shipped().unwrap();
        let late = e.embed("I'm late for work").unwrap();
        assert_eq!(late.len(), 384);
        assert!((late.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-5);
        assert_eq!(late, e.embed("I'm late for work").unwrap());
        let hurry = e.embed("hurry, I'm going to be late").unwrap();
        let turn = e.embed("the turn was too sharp").unwrap();
        assert!(cosine(&late, &hurry) > cosine(&late, &turn) + 0.2);
        // Morphology and typos still meet through character trigrams.
        let sharp = e.embed("take the turns less sharply").unwrap();
        assert!(cosine(&turn, &sharp) > cosine(&late, &sharp));
        // Nothing to say is a zero vector, not NaN.
        assert!(e.embed("  ...  ").unwrap().iter().all(|x| *x == 0.0));
    }
}
