//! The learned understanding stage: the request through a frozen sentence
//! encoder (all-MiniLM-L6-v2) and a softmax head trained by the project on
//! `assets/instructions/train.jsonl`, combined with the lexicon's reading by a
//! second small softmax regression (the combiner).
//!
//! Why two readers: the lexicon knows the sign of explicit manner words,
//! negation, complaints and two-sided requests; the encoder knows phrasing and
//! situations nobody listed, but places "corner hard" next to "don't corner so
//! hard". The combiner learns from out-of-fold head answers (lines the head
//! was not trained on) when to believe which, so its probabilities are
//! calibrated on new phrasing, not on the head's memory of its corpus.
//!
//! The head ships as `assets/policy/understanding_head.json` with the corpus's
//! and the encoder's sha256 and a probe embedding; `drivetune train
//! understanding` rebuilds it deterministically (zero start, full-batch Adam).

use crate::domain::ScenarioKind;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::Style;
use super::language::{Lexicon, Reading};
use crate::assets::{self, AssetError};

// Every probability vector here is over `Style::ALL`, in its order
// (`Style::index`).

/// A sentence encoder as this stage needs it (implemented by the MiniLM
/// embedder in `memory`, and by test encoders).
pub trait SentenceEncoder: Send + Sync {
    fn name(&self) -> &str;
    fn dim(&self) -> usize;
    /// An L2-normalised embedding of `dim()` values.
    fn encode(&self, text: &str) -> Result<Vec<f32>, String>;
}

#[derive(Debug, Error)]
pub enum UnderstandingError {
    #[error("sentence encoder: {0}")]
    Encoder(String),
    #[error(
        "the sentence encoder does not match the understanding head ({why}); retrain with `drivetune train understanding` or fetch the encoder the head names"
    )]
    Mismatch { why: String },
    #[error("understanding head {path}: {why}")]
    Head { path: String, why: String },
    #[error("training: {0}")]
    Training(String),
    #[error(transparent)]
    Asset(#[from] AssetError),
}

/// Training settings, `assets/policy/understanding.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The corpus files, trained on together.
    pub corpus: Vec<String>,
    /// The sets the reader is judged on unseen: a corpus request one of them
    /// repeats is left out of training.
    #[serde(default)]
    pub measured_sets: Vec<String>,
    /// How much a line of a corpus file counts when the combiner learns
    /// whom to trust (file name -> weight; a file not named counts 1).
    #[serde(default)]
    pub combiner_weights: std::collections::BTreeMap<String, f64>,
    pub folds: usize,
    pub l2: f64,
    pub epochs: usize,
    pub learning_rate: f64,
    pub scenario_features: bool,
    pub combiner_l2: f64,
    pub combiner_epochs: usize,
    pub probe_text: String,
    pub probe_min_cosine: f64,
    /// Below this combined probability a style the lexicon heard no word for
    /// is not taken: the request stays moderate.
    pub unsure_below: f64,
    /// A request that says only where to go (a navigation word, no cue)
    /// stays moderate whatever the encoder makes of its topic.
    #[serde(default)]
    pub navigation_alone_is_moderate: bool,
    /// A request the lexicon hears no word in (no cue, no navigation word)
    /// is the encoder's alone when the head gives its style at least this
    /// probability: the combiner learned from a corpus the lexicon was grown
    /// on, where such silence nearly always meant moderate. None: the
    /// combination decides.
    #[serde(default)]
    pub encoder_decides_silent_from: Option<f64>,
    /// A request with no navigation word is the encoder's when the head
    /// gives a style other than the combination's at least this probability,
    /// cues or none: on writing the lexicon was not grown on, a sure encoder
    /// is right more often than the cue that contradicts it. None: the
    /// combination decides.
    #[serde(default)]
    pub encoder_overrules_from: Option<f64>,
    /// The encoder's LoRA fine-tune (`scripts/train_encoder.py`): a file name,
    /// looked up in the models folder, then in `assets/policy/`. None: the
    /// frozen encoder.
    #[serde(default)]
    pub encoder_lora: Option<String>,
    /// The fine-tune's out-of-fold probabilities, written beside it; the
    /// combiner learns from them.
    #[serde(default)]
    pub encoder_oof: Option<String>,
}

impl TrainConfig {
    pub fn shipped() -> Result<TrainConfig, AssetError> {
        let cfg: TrainConfig = assets::parse_toml(assets::UNDERSTANDING)?;
        let bad = |m: &str| AssetError::Invalid {
            path: assets::UNDERSTANDING.0.into(),
            message: m.into(),
        };
        if cfg.folds < 2 {
            return Err(bad("folds must be at least 2"));
        }
        if !(cfg.l2 >= 0.0 && cfg.combiner_l2 >= 0.0 && cfg.learning_rate > 0.0) {
            return Err(bad("l2 must be >= 0 and learning_rate > 0"));
        }
        if !(cfg.probe_min_cosine > 0.0 && cfg.probe_min_cosine <= 1.0) {
            return Err(bad("probe_min_cosine must be in (0, 1]"));
        }
        Ok(cfg)
    }
}

/// A softmax regression over three classes: `weights` holds three rows of
/// `inputs + 1` values (the bias last).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Linear {
    pub inputs: usize,
    pub weights: Vec<f64>,
}

impl Linear {
    fn zeros(inputs: usize) -> Linear {
        Linear {
            inputs,
            weights: vec![0.0; 3 * (inputs + 1)],
        }
    }

    fn valid(&self) -> bool {
        self.weights.len() == 3 * (self.inputs + 1) && self.weights.iter().all(|w| w.is_finite())
    }

    pub fn probabilities(&self, x: &[f64]) -> [f64; 3] {
        let w = self.inputs + 1;
        let mut z = [0.0; 3];
        for (k, zk) in z.iter_mut().enumerate() {
            let row = &self.weights[k * w..(k + 1) * w];
            *zk = row[self.inputs] + row.iter().zip(x).map(|(a, b)| a * b).sum::<f64>();
        }
        softmax(z)
    }
}

fn softmax(z: [f64; 3]) -> [f64; 3] {
    let m = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e = z.map(|v| (v - m).exp());
    let s: f64 = e.iter().sum();
    e.map(|v| v / s)
}

/// Fits a softmax regression by full-batch Adam from zero weights: the same
/// data in the same order gives the same weights.
pub(crate) fn fit(xs: &[Vec<f64>], ys: &[usize], l2: f64, epochs: usize, lr: f64) -> Linear {
    fit_weighted(xs, ys, &vec![1.0; xs.len()], l2, epochs, lr)
}

/// [`fit`] with a weight per line: a line of weight 0.5 counts as half a
/// line in the mean cross-entropy.
pub(crate) fn fit_weighted(
    xs: &[Vec<f64>],
    ys: &[usize],
    weights: &[f64],
    l2: f64,
    epochs: usize,
    lr: f64,
) -> Linear {
    debug_assert_eq!(weights.len(), xs.len(), "one weight per line");
    let inputs = xs.first().map_or(0, Vec::len);
    let mut model = Linear::zeros(inputs);
    if xs.is_empty() {
        return model;
    }
    let w = inputs + 1;
    let n: f64 = weights.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-8);
    let mut m = vec![0.0; model.weights.len()];
    let mut v = vec![0.0; model.weights.len()];
    let mut grad = vec![0.0; model.weights.len()];
    for step in 1..=epochs {
        grad.iter_mut().for_each(|g| *g = 0.0);
        for ((x, &y), &weight) in xs.iter().zip(ys).zip(weights) {
            let p = model.probabilities(x);
            for k in 0..3 {
                let d = weight * (p[k] - if k == y { 1.0 } else { 0.0 });
                let row = &mut grad[k * w..(k + 1) * w];
                for (g, xi) in row.iter_mut().zip(x) {
                    *g += d * xi;
                }
                row[inputs] += d;
            }
        }
        for (i, g) in grad.iter_mut().enumerate() {
            *g /= n;
            if i % w != inputs {
                *g += l2 * model.weights[i];
            }
        }
        let (c1, c2) = (1.0 - b1.powi(step as i32), 1.0 - b2.powi(step as i32));
        for i in 0..model.weights.len() {
            m[i] = b1 * m[i] + (1.0 - b1) * grad[i];
            v[i] = b2 * v[i] + (1.0 - b2) * grad[i] * grad[i];
            model.weights[i] -= lr * (m[i] / c1) / ((v[i] / c2).sqrt() + eps);
        }
    }
    model
}

/// The head's input: the embedding scaled to unit variance per value (an
/// L2-normalised vector has values of about 1/sqrt(dim)), then the scenario
/// one-hot when the config asks for it.
fn head_input(embedding: &[f32], scenario: Option<ScenarioKind>, with_scenario: bool) -> Vec<f64> {
    let scale = (embedding.len().max(1) as f64).sqrt();
    let mut x: Vec<f64> = embedding.iter().map(|v| f64::from(*v) * scale).collect();
    if with_scenario {
        x.extend(ScenarioKind::ALL.map(|s| if scenario == Some(s) { 1.0 } else { 0.0 }));
    }
    x
}

/// What the combiner sees of the lexicon's reading.
fn lexicon_features(r: &Reading) -> [f64; 10] {
    let (firmer, gentler) = r.sides();
    let is = |s: Style| if r.style == s { 1.0 } else { 0.0 };
    [
        firmer.tanh(),
        gentler.tanh(),
        r.score.tanh(),
        is(Style::Conservative),
        is(Style::Moderate),
        is(Style::Aggressive),
        if r.ordinary > 0.0 { 1.0 } else { 0.0 },
        if r.cues.iter().any(|h| h.negated) {
            1.0
        } else {
            0.0
        },
        if r.cues.is_empty() { 1.0 } else { 0.0 },
        if r.navigation { 1.0 } else { 0.0 },
    ]
}

fn combiner_input(head: [f64; 3], r: &Reading) -> Vec<f64> {
    let mut x: Vec<f64> = head.iter().map(|p| p.max(1e-6).ln()).collect();
    x.extend(lexicon_features(r));
    x
}

/// Where the head came from: enough to rebuild it and to refuse an encoder it
/// was not trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub corpus: Vec<String>,
    /// One per corpus file, in order.
    pub corpus_sha256: Vec<String>,
    pub lines: usize,
    pub encoder: String,
    pub encoder_sha256: String,
    pub dim: usize,
    /// The probe sentence's embedding (its first values).
    pub probe: Vec<f32>,
    pub config: TrainConfig,
    /// The encoder's LoRA adapter file, when the config names one.
    #[serde(default)]
    pub encoder_lora_sha256: Option<String>,
}

/// What `scripts/train_encoder.py` writes beside the encoder's adapter: each
/// corpus line's style probabilities from an encoder fine-tuned without the
/// line's fold, and what ties them to the adapter and the corpus.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EncoderOutOfFold {
    /// sha256 of `drivetune train understanding --export-tokens`' output.
    pub tokens_sha256: String,
    pub adapter_sha256: String,
    /// The corpus's first line through the fine-tuned encoder as the script
    /// computed it (llama.cpp must agree).
    pub check_embedding: Vec<f32>,
    pub probabilities: Vec<[f64; 3]>,
}

impl EncoderOutOfFold {
    pub fn parse(path: &str, text: &str) -> Result<EncoderOutOfFold, UnderstandingError> {
        let bad = |why: String| UnderstandingError::Head {
            path: path.to_string(),
            why,
        };
        let o: EncoderOutOfFold = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        let is_distribution = |p: &[f64; 3]| {
            p.iter().all(|v| (0.0..=1.0).contains(v)) && (p.iter().sum::<f64>() - 1.0).abs() < 1e-3
        };
        if !o.probabilities.iter().all(is_distribution) {
            return Err(bad("a line's probabilities are not a distribution".into()));
        }
        Ok(o)
    }
}

/// The k-fold figures of a training run, style hit in % by directness level
/// (1, 2, 3) and overall, for each reader.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldFigures {
    pub lexicon: [f64; 4],
    pub encoder: [f64; 4],
    pub combined: [f64; 4],
}

impl FoldFigures {
    /// Each reader's style hit by level on `examples`, read as `r` says.
    pub fn of(examples: &[Example], r: &Readings) -> FoldFigures {
        FoldFigures {
            lexicon: hit_by_level(examples, &r.lexicon),
            encoder: hit_by_level(examples, &r.encoder),
            combined: hit_by_level(examples, &r.combined),
        }
    }
}

/// The k-fold figures of the lines of one corpus file (each line answered by
/// a head and a combiner that never saw it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FileFigures {
    pub file: String,
    pub lines: usize,
    pub figures: FoldFigures,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadFile {
    pub format: u32,
    pub provenance: Provenance,
    pub cross_validation: FoldFigures,
    pub cross_validation_by_file: Vec<FileFigures>,
    pub head: Linear,
    pub combiner: Linear,
}

const FORMAT: u32 = 1;
const PROBE_VALUES: usize = 16;

impl HeadFile {
    pub fn shipped() -> Result<HeadFile, UnderstandingError> {
        HeadFile::parse(assets::UNDERSTANDING_HEAD)
    }

    pub fn parse((path, text): (&str, &str)) -> Result<HeadFile, UnderstandingError> {
        let bad = |why: String| UnderstandingError::Head {
            path: path.to_string(),
            why,
        };
        let h: HeadFile = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if h.format != FORMAT {
            return Err(bad(format!(
                "format {} (this build reads {FORMAT})",
                h.format
            )));
        }
        let head_inputs = h.provenance.dim
            + if h.provenance.config.scenario_features {
                3
            } else {
                0
            };
        if h.head.inputs != head_inputs || !h.head.valid() || !h.combiner.valid() {
            return Err(bad("weights do not fit the recorded encoder width".into()));
        }
        if h.combiner.inputs != 3 + 10 {
            return Err(bad("the combiner has the wrong number of inputs".into()));
        }
        Ok(h)
    }
}

/// One labelled line of a corpus.
#[derive(Debug, Clone)]
pub struct Example {
    pub text: String,
    pub scenario: Option<ScenarioKind>,
    pub style: Style,
    pub level: u8,
    /// Variants of one written phrase share a group (and a fold).
    pub group: Option<u32>,
    /// Which corpus file the line came from (its index in the config's list).
    pub source: usize,
}

/// What the stage made of one request.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub(crate) struct Judgement {
    /// The head alone, [conservative, moderate, aggressive].
    pub encoder: [f64; 3],
    /// Head and lexicon combined.
    pub combined: [f64; 3],
    pub style: Style,
    /// The deciding reader's probability of `style`.
    pub confidence: f64,
    pub decider: Decider,
}

pub struct Understanding {
    encoder: Arc<dyn SentenceEncoder>,
    file: HeadFile,
}

pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum();
    let na: f64 = a.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

pub(crate) fn argmax(p: &[f64; 3]) -> usize {
    let mut best = 0;
    for k in 1..3 {
        if p[k] > p[best] {
            best = k;
        }
    }
    best
}

impl Understanding {
    /// Pairs an encoder with a head, refusing an encoder of another name or
    /// width, or one that does not reproduce the head's probe embedding.
    pub fn new(
        encoder: Arc<dyn SentenceEncoder>,
        file: HeadFile,
    ) -> Result<Understanding, UnderstandingError> {
        let p = &file.provenance;
        if encoder.name() != p.encoder || encoder.dim() != p.dim {
            return Err(UnderstandingError::Mismatch {
                why: format!(
                    "the head was trained on {} ({} values), the encoder is {} ({} values)",
                    p.encoder,
                    p.dim,
                    encoder.name(),
                    encoder.dim()
                ),
            });
        }
        let probe = encoder
            .encode(&p.config.probe_text)
            .map_err(UnderstandingError::Encoder)?;
        let n = p.probe.len().min(probe.len());
        let c = cosine(&probe[..n], &p.probe[..n]);
        if c < p.config.probe_min_cosine {
            return Err(UnderstandingError::Mismatch {
                why: format!(
                    "its embedding of the probe sentence differs from the recorded one (cosine {c:.4} < {})",
                    p.config.probe_min_cosine
                ),
            });
        }
        Ok(Understanding { encoder, file })
    }

    pub fn encoder_name(&self) -> &str {
        self.encoder.name()
    }

    pub fn head_file(&self) -> &HeadFile {
        &self.file
    }

    pub(crate) fn judge(
        &self,
        text: &str,
        scenario: Option<ScenarioKind>,
        reading: &Reading,
    ) -> Result<Judgement, UnderstandingError> {
        let e = self
            .encoder
            .encode(text)
            .map_err(UnderstandingError::Encoder)?;
        if e.len() != self.file.provenance.dim {
            return Err(UnderstandingError::Encoder(format!(
                "{} values where the head expects {}",
                e.len(),
                self.file.provenance.dim
            )));
        }
        Ok(judge_with(&self.file, &e, scenario, reading))
    }
}

/// Who decided a request's style.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Decider {
    /// The combiner (head and lexicon together), or the moderate default.
    Combination,
    /// The head alone, on a request the lexicon heard nothing in.
    Encoder,
}

/// The encoder's style where the lexicon heard nothing at all and the head
/// is sure enough; else the combined style, except that a direction no known
/// word asked for and the combination is unsure of stays moderate (the
/// sensible default), and that a very sure encoder overrules the combination
/// on a request that names no place to go.
fn style_of(
    combined: &[f64; 3],
    encoder: &[f64; 3],
    r: &Reading,
    cfg: &TrainConfig,
) -> (usize, Decider) {
    if let Some(from) = cfg.encoder_decides_silent_from {
        let e = argmax(encoder);
        if r.cues.is_empty() && !r.navigation && encoder[e] >= from {
            return (e, Decider::Encoder);
        }
    }
    let k = argmax(combined);
    let unsure = combined[k] < cfg.unsure_below;
    let k = if k != 1
        && r.cues.is_empty()
        && (unsure || cfg.navigation_alone_is_moderate && r.navigation)
    {
        1
    } else {
        k
    };
    if let Some(from) = cfg.encoder_overrules_from {
        let e = argmax(encoder);
        if e != k && !r.navigation && encoder[e] >= from {
            return (e, Decider::Encoder);
        }
    }
    (k, Decider::Combination)
}

fn judge_with(
    file: &HeadFile,
    embedding: &[f32],
    scenario: Option<ScenarioKind>,
    r: &Reading,
) -> Judgement {
    let cfg = &file.provenance.config;
    let x = head_input(embedding, scenario, cfg.scenario_features);
    let encoder = file.head.probabilities(&x);
    let combined = file.combiner.probabilities(&combiner_input(encoder, r));
    let (k, decider) = style_of(&combined, &encoder, r, cfg);
    let confidence = match decider {
        Decider::Encoder => encoder[k],
        Decider::Combination => combined[k],
    };
    Judgement {
        encoder,
        combined,
        style: Style::ALL[k],
        confidence,
        decider,
    }
}

/// Lines by fold: by the line's group (a phrase and its variants together),
/// else by position (the corpus file is already shuffled by its generator).
pub fn fold_of(e: &Example, i: usize, folds: usize) -> usize {
    e.group.map_or(i, |g| g as usize + e.source) % folds
}

/// Style hit in % by level 1, 2, 3 and overall.
pub fn hit_by_level(examples: &[Example], predicted: &[Style]) -> [f64; 4] {
    let mut n = [0usize; 4];
    let mut hit = [0usize; 4];
    for (e, p) in examples.iter().zip(predicted) {
        let l = usize::from(e.level.clamp(1, 3)) - 1;
        for i in [l, 3] {
            n[i] += 1;
            if *p == e.style {
                hit[i] += 1;
            }
        }
    }
    std::array::from_fn(|i| {
        if n[i] == 0 {
            0.0
        } else {
            100.0 * hit[i] as f64 / n[i] as f64
        }
    })
}

/// Everything a training run needs besides the corpus.
pub struct TrainInputs<'a> {
    pub encoder: &'a dyn SentenceEncoder,
    pub encoder_sha256: String,
    pub lexicon: &'a Lexicon,
    /// One per file of `config.corpus`.
    pub corpus_sha256: Vec<String>,
    pub config: &'a TrainConfig,
    /// The fine-tuned encoder's out-of-fold probabilities, one per corpus
    /// line; None: the head's own k-fold answers (a frozen encoder never saw
    /// the lines).
    pub encoder_oof: Option<&'a [[f64; 3]]>,
    pub encoder_lora_sha256: Option<String>,
}

/// Embeds every line (the slow part), then trains the head and the combiner.
pub fn train(
    inputs: &TrainInputs<'_>,
    corpus: &[Example],
    mut progress: impl FnMut(usize, usize),
) -> Result<HeadFile, UnderstandingError> {
    if corpus.len() < 3 * inputs.config.folds {
        return Err(UnderstandingError::Training(format!(
            "{} lines are too few for {} folds",
            corpus.len(),
            inputs.config.folds
        )));
    }
    let mut embeddings = Vec::with_capacity(corpus.len());
    for (i, e) in corpus.iter().enumerate() {
        embeddings.push(
            inputs
                .encoder
                .encode(&e.text)
                .map_err(UnderstandingError::Encoder)?,
        );
        progress(i + 1, corpus.len());
    }
    train_on_embeddings(inputs, corpus, &embeddings)
}

/// Each line's weight in the combiner's training, from the config's
/// per-file weights; a weight that names no corpus file, or is negative or
/// not a number, is refused rather than silently ignored.
fn combiner_weights(cfg: &TrainConfig, corpus: &[Example]) -> Result<Vec<f64>, UnderstandingError> {
    for (file, w) in &cfg.combiner_weights {
        if !cfg.corpus.contains(file) {
            return Err(UnderstandingError::Training(format!(
                "combiner_weights names {file}, which is not in the corpus"
            )));
        }
        if !(w.is_finite() && *w >= 0.0) {
            return Err(UnderstandingError::Training(format!(
                "combiner weight {w} for {file} is not a number >= 0"
            )));
        }
    }
    Ok(corpus
        .iter()
        .map(|e| {
            cfg.corpus
                .get(e.source)
                .and_then(|f| cfg.combiner_weights.get(f))
                .copied()
                .unwrap_or(1.0)
        })
        .collect())
}

/// Each line's probabilities from a head trained without the line's fold.
fn head_out_of_fold(
    corpus: &[Example],
    xs: &[Vec<f64>],
    ys: &[usize],
    cfg: &TrainConfig,
) -> Vec<[f64; 3]> {
    let mut oof = vec![[0.0; 3]; corpus.len()];
    for f in 0..cfg.folds {
        let (tx, ty): (Vec<Vec<f64>>, Vec<usize>) = (0..corpus.len())
            .filter(|&i| fold_of(&corpus[i], i, cfg.folds) != f)
            .map(|i| (xs[i].clone(), ys[i]))
            .unzip();
        let head = fit(&tx, &ty, cfg.l2, cfg.epochs, cfg.learning_rate);
        for i in (0..corpus.len()).filter(|&i| fold_of(&corpus[i], i, cfg.folds) == f) {
            oof[i] = head.probabilities(&xs[i]);
        }
    }
    oof
}

/// The training proper, from embeddings already computed.
pub(crate) fn train_on_embeddings(
    inputs: &TrainInputs<'_>,
    corpus: &[Example],
    embeddings: &[Vec<f32>],
) -> Result<HeadFile, UnderstandingError> {
    let cfg = inputs.config;
    let dim = inputs.encoder.dim();
    if embeddings.iter().any(|e| e.len() != dim) {
        return Err(UnderstandingError::Encoder(format!(
            "an embedding does not have {dim} values"
        )));
    }
    let xs: Vec<Vec<f64>> = corpus
        .iter()
        .zip(embeddings)
        .map(|(c, e)| head_input(e, c.scenario, cfg.scenario_features))
        .collect();
    let ys: Vec<usize> = corpus.iter().map(|c| c.style.index()).collect();
    let readings: Vec<Reading> = corpus
        .iter()
        .map(|c| inputs.lexicon.read(&c.text))
        .collect();

    // Out-of-fold head probabilities: each fold answered by a head that never
    // saw it — or, for a fine-tuned encoder (which saw every line), by an
    // encoder fine-tuned without the fold.
    let oof = match inputs.encoder_oof {
        Some(given) if given.len() != corpus.len() => {
            return Err(UnderstandingError::Training(format!(
                "the encoder's out-of-fold file has {} lines, the corpus {}",
                given.len(),
                corpus.len()
            )));
        }
        Some(given) => given.to_vec(),
        None => head_out_of_fold(corpus, &xs, &ys, cfg),
    };
    let cx: Vec<Vec<f64>> = oof
        .iter()
        .zip(&readings)
        .map(|(p, r)| combiner_input(*p, r))
        .collect();

    // The k-fold figure of the combination: a combiner trained without fold f
    // answers fold f.
    let weights = combiner_weights(cfg, corpus)?;
    let mut combined_pred = vec![Style::Moderate; corpus.len()];
    for f in 0..cfg.folds {
        let train_on: Vec<usize> = (0..corpus.len())
            .filter(|&i| fold_of(&corpus[i], i, cfg.folds) != f)
            .collect();
        let tx: Vec<Vec<f64>> = train_on.iter().map(|&i| cx[i].clone()).collect();
        let ty: Vec<usize> = train_on.iter().map(|&i| ys[i]).collect();
        let tw: Vec<f64> = train_on.iter().map(|&i| weights[i]).collect();
        let comb = fit_weighted(
            &tx,
            &ty,
            &tw,
            cfg.combiner_l2,
            cfg.combiner_epochs,
            cfg.learning_rate,
        );
        for i in (0..corpus.len()).filter(|&i| fold_of(&corpus[i], i, cfg.folds) == f) {
            let p = comb.probabilities(&cx[i]);
            combined_pred[i] = Style::ALL[style_of(&p, &oof[i], &readings[i], cfg).0];
        }
    }
    let out_of_fold = Readings {
        lexicon: readings.iter().map(|r| r.style).collect(),
        encoder: oof.iter().map(|p| Style::ALL[argmax(p)]).collect(),
        combined: combined_pred,
    };
    let figures = |keep: &dyn Fn(&Example) -> bool| {
        let idx: Vec<usize> = (0..corpus.len()).filter(|&i| keep(&corpus[i])).collect();
        let ex: Vec<Example> = idx.iter().map(|&i| corpus[i].clone()).collect();
        FoldFigures::of(&ex, &out_of_fold.pick(&idx))
    };
    let cross_validation = figures(&|_| true);
    let cross_validation_by_file = cfg
        .corpus
        .iter()
        .enumerate()
        .map(|(k, file)| FileFigures {
            file: file.clone(),
            lines: corpus.iter().filter(|e| e.source == k).count(),
            figures: figures(&|e| e.source == k),
        })
        .collect();

    let head = fit(&xs, &ys, cfg.l2, cfg.epochs, cfg.learning_rate);
    let combiner = fit_weighted(
        &cx,
        &ys,
        &weights,
        cfg.combiner_l2,
        cfg.combiner_epochs,
        cfg.learning_rate,
    );
    let probe = inputs
        .encoder
        .encode(&cfg.probe_text)
        .map_err(UnderstandingError::Encoder)?;
    Ok(HeadFile {
        format: FORMAT,
        provenance: Provenance {
            corpus: cfg.corpus.clone(),
            corpus_sha256: inputs.corpus_sha256.clone(),
            lines: corpus.len(),
            encoder: inputs.encoder.name().to_string(),
            encoder_sha256: inputs.encoder_sha256.clone(),
            dim,
            probe: probe.into_iter().take(PROBE_VALUES).collect(),
            config: cfg.clone(),
            encoder_lora_sha256: inputs.encoder_lora_sha256.clone(),
        },
        cross_validation,
        cross_validation_by_file,
        head,
        combiner,
    })
}

/// What each reader made of every line of a set, for the evaluation table.
#[derive(Debug, Clone, Default)]
pub struct Readings {
    pub lexicon: Vec<Style>,
    /// The encoder's head alone.
    pub encoder: Vec<Style>,
    pub combined: Vec<Style>,
}

impl Readings {
    /// The readings of the lines at `idx`, in that order.
    pub fn pick(&self, idx: &[usize]) -> Readings {
        let take = |v: &[Style]| idx.iter().map(|&i| v[i]).collect();
        Readings {
            lexicon: take(&self.lexicon),
            encoder: take(&self.encoder),
            combined: take(&self.combined),
        }
    }
}

pub fn read_all(
    u: &Understanding,
    lexicon: &Lexicon,
    examples: &[Example],
) -> Result<Readings, UnderstandingError> {
    Ok(Readings::of_lines(&read_lines(u, lexicon, examples)?))
}

impl Readings {
    /// The table's readings of lines already read.
    pub fn of_lines(lines: &[LineReading]) -> Readings {
        Readings {
            lexicon: lines.iter().map(|l| l.lexicon).collect(),
            encoder: lines
                .iter()
                .map(|l| Style::ALL[argmax(&l.encoder)])
                .collect(),
            combined: lines.iter().map(|l| l.style).collect(),
        }
    }
}

/// Everything both readers made of one line, for reading misses
/// (`eval understanding --lines`).
#[derive(Debug, Clone, Serialize)]
pub struct LineReading {
    pub text: String,
    pub level: u8,
    pub expected: Style,
    pub lexicon: Style,
    /// The weight of the lexicon's cues pushing firmer and gentler (both >= 0).
    pub firmer: f64,
    pub gentler: f64,
    pub cues: Vec<String>,
    /// Whether the lexicon heard a word that says where to go.
    pub navigation: bool,
    /// The head alone and the combination, [conservative, moderate, aggressive].
    pub encoder: [f64; 3],
    pub combined: [f64; 3],
    pub style: Style,
    pub decider: Decider,
}

pub fn read_lines(
    u: &Understanding,
    lexicon: &Lexicon,
    examples: &[Example],
) -> Result<Vec<LineReading>, UnderstandingError> {
    examples
        .iter()
        .map(|e| {
            let r = lexicon.read(&e.text);
            let j = u.judge(&e.text, e.scenario, &r)?;
            let (firmer, gentler) = r.sides();
            Ok(LineReading {
                text: e.text.clone(),
                level: e.level,
                expected: e.style,
                lexicon: r.style,
                firmer,
                gentler,
                cues: r
                    .cues
                    .iter()
                    .map(|h| format!("{}{}", h.cue, if h.negated { " (negated)" } else { "" }))
                    .collect(),
                navigation: r.navigation,
                encoder: j.encoder,
                combined: j.combined,
                style: j.style,
                decider: j.decider,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A request that only says where to go stays moderate however sure the
    /// combination is; with a cue, or with the rule off, the combination decides.
    #[test]
    fn navigation_alone_stays_moderate() {
        let mut cfg = TrainConfig::shipped().unwrap();
        let lexicon = Lexicon::shipped().unwrap();
        let errand = lexicon.read("park behind the grey hatchback so I can say hello");
        assert!(errand.navigation && errand.cues.is_empty(), "{errand:?}");
        let sure = [0.05, 0.05, 0.9];
        cfg.navigation_alone_is_moderate = true;
        assert_eq!(style_of(&sure, &sure, &errand, &cfg).0, 1);
        let hurried = lexicon.read("park behind the grey hatchback, hurry");
        assert!(hurried.navigation && !hurried.cues.is_empty());
        assert_eq!(style_of(&sure, &sure, &hurried, &cfg).0, 2);
        cfg.navigation_alone_is_moderate = false;
        assert_eq!(style_of(&sure, &sure, &errand, &cfg).0, 2);
        assert!(!lexicon.read("stop second-guessing every gap").navigation);
    }

    /// Where the lexicon hears nothing at all, a sure encoder decides even
    /// against the combination; a cue or a navigation word leaves it to the
    /// combination, and so does an unsure encoder.
    #[test]
    fn a_sure_encoder_decides_what_the_lexicon_does_not_hear() {
        let mut cfg = TrainConfig::shipped().unwrap();
        cfg.encoder_decides_silent_from = Some(0.6);
        let lexicon = Lexicon::shipped().unwrap();
        let silent = lexicon.read("the bakery sells out by eight");
        assert!(silent.cues.is_empty() && !silent.navigation, "{silent:?}");
        let moderate = [0.1, 0.8, 0.1];
        let eager = [0.05, 0.25, 0.7];
        assert_eq!(
            style_of(&moderate, &eager, &silent, &cfg),
            (2, Decider::Encoder)
        );
        let unsure = [0.3, 0.25, 0.45];
        assert_eq!(
            style_of(&moderate, &unsure, &silent, &cfg),
            (1, Decider::Combination)
        );
        let errand = lexicon.read("park behind the grey hatchback so I can say hello");
        assert_eq!(
            style_of(&moderate, &eager, &errand, &cfg).1,
            Decider::Combination
        );
        let heard = lexicon.read("take it easy");
        assert!(!heard.cues.is_empty());
        assert_eq!(
            style_of(&moderate, &eager, &heard, &cfg).1,
            Decider::Combination
        );
        cfg.encoder_decides_silent_from = None;
        assert_eq!(style_of(&moderate, &eager, &silent, &cfg).0, 1);
    }

    /// A very sure encoder overrules the combination and the cue it
    /// contradicts; a less sure one, a navigation word or the rule off leave
    /// the combination's answer.
    #[test]
    fn a_very_sure_encoder_overrules_a_cue() {
        let mut cfg = TrainConfig::shipped().unwrap();
        cfg.encoder_overrules_from = Some(0.95);
        let lexicon = Lexicon::shipped().unwrap();
        let heard = lexicon.read("a tortoise would be quicker");
        assert!(!heard.cues.is_empty() && !heard.navigation, "{heard:?}");
        let gentle = [0.8, 0.15, 0.05];
        let eager = [0.01, 0.02, 0.97];
        assert_eq!(
            style_of(&gentle, &eager, &heard, &cfg),
            (2, Decider::Encoder)
        );
        let fairly = [0.05, 0.05, 0.9];
        assert_eq!(
            style_of(&gentle, &fairly, &heard, &cfg),
            (0, Decider::Combination)
        );
        let errand = lexicon.read("park behind the grey hatchback, gently");
        assert!(errand.navigation);
        assert_eq!(
            style_of(&gentle, &eager, &errand, &cfg),
            (0, Decider::Combination)
        );
        cfg.encoder_overrules_from = None;
        assert_eq!(style_of(&gentle, &eager, &heard, &cfg).0, 0);
    }

    /// Three clusters, one per class: the fit separates them, from zero weights,
    /// the same way twice.
    #[test]
    fn fit_separates_clusters_deterministically() {
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for i in 0..60 {
            let k = i % 3;
            let jitter = (i as f64 * 0.37).sin() * 0.2;
            let mut x = vec![0.0; 4];
            x[k] = 1.0 + jitter;
            x[3] = jitter;
            xs.push(x);
            ys.push(k);
        }
        let a = fit(&xs, &ys, 1e-3, 200, 0.05);
        let b = fit(&xs, &ys, 1e-3, 200, 0.05);
        assert_eq!(a, b);
        for (x, y) in xs.iter().zip(&ys) {
            assert_eq!(argmax(&a.probabilities(x)), *y);
        }
        let p = a.probabilities(&xs[0]);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        // A line of weight 0 is not learnt from: the fit is the fit without
        // it; weight 1 everywhere is the plain fit.
        let mut noisy_x = xs.clone();
        let mut noisy_y = ys.clone();
        noisy_x.push(vec![5.0, 0.0, 0.0, 0.0]);
        noisy_y.push(2);
        let mut w = vec![1.0; xs.len()];
        w.push(0.0);
        let c = fit_weighted(&noisy_x, &noisy_y, &w, 1e-3, 200, 0.05);
        for (x, y) in c.weights.iter().zip(&a.weights) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        assert_eq!(
            fit_weighted(&xs, &ys, &vec![1.0; xs.len()], 1e-3, 200, 0.05),
            a
        );
    }

    #[test]
    fn combiner_weights_name_corpus_files_and_are_not_negative() {
        let mut cfg = TrainConfig::shipped().unwrap();
        let line = |source| Example {
            text: "go".into(),
            scenario: None,
            style: Style::Moderate,
            level: 1,
            group: None,
            source,
        };
        let first = cfg.corpus[0].clone();
        cfg.combiner_weights = [(first.clone(), 0.25)].into();
        assert_eq!(
            combiner_weights(&cfg, &[line(0), line(1)]).unwrap(),
            [0.25, 1.0]
        );
        cfg.combiner_weights = [("assets/instructions/nope.jsonl".to_string(), 1.0)].into();
        let e = combiner_weights(&cfg, &[line(0)]).unwrap_err().to_string();
        assert!(e.contains("nope.jsonl"), "{e}");
        cfg.combiner_weights = [(first, -1.0)].into();
        assert!(combiner_weights(&cfg, &[line(0)]).is_err());
    }

    #[test]
    fn hit_by_level_counts_each_level_and_all() {
        let ex = |style, level| Example {
            text: String::new(),
            scenario: None,
            style,
            level,
            group: None,
            source: 0,
        };
        let set = [
            ex(Style::Aggressive, 1),
            ex(Style::Moderate, 2),
            ex(Style::Conservative, 3),
            ex(Style::Conservative, 3),
        ];
        let got = hit_by_level(
            &set,
            &[
                Style::Aggressive,
                Style::Aggressive,
                Style::Conservative,
                Style::Moderate,
            ],
        );
        assert_eq!(got, [100.0, 0.0, 50.0, 50.0]);
    }

    #[test]
    fn a_damaged_head_file_is_refused_with_its_path() {
        let err = HeadFile::parse(("x/head.json", "{\"format\": 1}")).unwrap_err();
        assert!(err.to_string().contains("x/head.json"), "{err}");
        let mut h = HeadFile::shipped().unwrap();
        h.head.weights.pop();
        let text = serde_json::to_string(&h).unwrap();
        let err = HeadFile::parse(("y.json", &text)).unwrap_err();
        assert!(err.to_string().contains("do not fit"), "{err}");
    }
}
