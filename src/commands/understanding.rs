//! `drivetune train understanding` (the learned reader's head, from the
//! training corpus) and `drivetune eval understanding` (the lexicon alone, the
//! encoder alone and the combination on any instruction sets, the k-fold
//! figure of the shipped head, and real passengers' commands from Talk2Car).

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::Serialize;
use sha2::{Digest, Sha256};

use drivetune::eval::{Instruction, read_instructions, reader_corpus};
use drivetune::memory::MiniLmEmbedder;
use drivetune::onboard::{sha256_file, token_export, training_encoder};
use drivetune::policy::language::Lexicon;
use drivetune::policy::understanding::{
    Example, FileFigures, FoldFigures, HeadFile, Readings, TrainConfig, TrainInputs, read_all,
    read_lines, train,
};
use drivetune::policy::{Style, Understanding};

#[derive(Args)]
pub struct TrainArgs {
    /// JSONL corpus files, trained on together (default: those assets/policy/understanding.toml names).
    #[arg(long, value_name = "FILE", value_delimiter = ',')]
    corpus: Vec<PathBuf>,
    /// Where the head goes.
    #[arg(
        long,
        value_name = "FILE",
        default_value = "assets/policy/understanding_head.json"
    )]
    out: PathBuf,
    /// The sentence encoder (default: $DRIVETUNE_MODELS or models/all-MiniLM-L6-v2.gguf).
    #[arg(long, value_name = "FILE")]
    encoder: Option<PathBuf>,
    /// Write the corpus as the encoder's token ids, with each line's style,
    /// level and fold (what `scripts/train_encoder.py` fine-tunes on), print
    /// its sha256, and train nothing.
    #[arg(long, value_name = "FILE")]
    export_tokens: Option<PathBuf>,
}

#[derive(Args)]
pub struct EvalArgs {
    /// Instruction sets (JSONL); repeat or comma-separate.
    #[arg(long, value_delimiter = ',', default_values = ["assets/instructions/dev.jsonl", "assets/instructions/sealed.jsonl"])]
    instructions: Vec<PathBuf>,
    /// Talk2Car's commands file (`{"commands":[{"command":...}]}`): the share read as a style.
    #[arg(long, value_name = "FILE")]
    talk2car: Option<PathBuf>,
    /// The head to evaluate (default: the shipped one).
    #[arg(long, value_name = "FILE")]
    head: Option<PathBuf>,
    #[arg(long, value_name = "FILE")]
    encoder: Option<PathBuf>,
    #[arg(long)]
    json: bool,
    /// Write what both readers made of every line of the instruction sets
    /// (JSONL: cues, the head's and the combination's probabilities), to read
    /// the misses.
    #[arg(long, value_name = "FILE")]
    lines: Option<PathBuf>,
}

/// For `--help`: whether the learned reader will be on (its files are looked
/// at, not loaded).
pub fn help_line() -> String {
    let path = MiniLmEmbedder::default_path();
    match HeadFile::shipped() {
        Err(e) => format!("Learned reader: off ({e}); requests are read by the lexicon alone."),
        Ok(_) if !path.is_file() => format!(
            "Learned reader: off, {} is missing (`python3 scripts/fetch_models.py minilm` fetches it); requests are read by the lexicon alone.",
            path.display()
        ),
        Ok(_) => format!("Learned reader: on ({}, with the lexicon).", path.display()),
    }
}

fn examples(set: &[Instruction], source: usize) -> Vec<Example> {
    set.iter().map(|i| i.example(source)).collect()
}

pub fn train_understanding(args: TrainArgs) -> Result<()> {
    // The head learns from the lexicon's readings, with the settings of
    // understanding.toml, both as embedded.
    super::require_built_from_checkout(
        Some(&["policy/lexicon.toml", "policy/understanding.toml"]),
        "training",
    )?;
    let mut config = TrainConfig::shipped()?;
    if !args.corpus.is_empty() {
        config.corpus = args
            .corpus
            .iter()
            .map(|c| c.display().to_string())
            .collect();
    }
    let files: Vec<PathBuf> = config.corpus.iter().map(PathBuf::from).collect();
    let measured: Vec<PathBuf> = config.measured_sets.iter().map(PathBuf::from).collect();
    let (corpus, left_out) = reader_corpus(&files, &measured)?;
    let mut corpus_sha256 = Vec::new();
    for path in &files {
        corpus_sha256.push(sha256_file(path)?);
    }
    if !left_out.is_empty() {
        println!(
            "left out {} request(s) that a measured set repeats ({}): {}",
            left_out.len(),
            config.measured_sets.join(", "),
            left_out
                .iter()
                .map(|i| format!("\"{}\"", i.text))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let encoder_path = args
        .encoder
        .clone()
        .unwrap_or_else(MiniLmEmbedder::default_path);
    if let Some(out) = &args.export_tokens {
        let encoder = MiniLmEmbedder::open(&encoder_path).map_err(|e| anyhow::anyhow!("{e}"))?;
        let text = token_export(&encoder, &corpus, config.folds);
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(out, &text).with_context(|| format!("writing {}", out.display()))?;
        println!(
            "{}: {} lines of {}; tokens sha256 {:x}",
            out.display(),
            corpus.len(),
            config.corpus.join(" + "),
            Sha256::digest(text.as_bytes())
        );
        return Ok(());
    }
    let t = training_encoder(&encoder_path, &config, &corpus)?;
    let lexicon = Lexicon::shipped()?;
    let inputs = TrainInputs {
        encoder: &t.encoder,
        encoder_sha256: t.encoder_sha256.clone(),
        lexicon: &lexicon,
        corpus_sha256,
        config: &config,
        encoder_oof: t.out_of_fold.as_ref().map(|o| o.probabilities.as_slice()),
        encoder_lora_sha256: t.adapter_sha256.clone(),
    };
    let started = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let head = train(&inputs, &corpus, |done, all| {
        if tty && (done % 50 == 0 || done == all) {
            eprint!("\rembedding the corpus: {done}/{all}");
            let _ = std::io::stderr().flush();
        }
    })?;
    if tty {
        eprintln!();
    }
    let text = serde_json::to_string_pretty(&head)? + "\n";
    std::fs::write(&args.out, text).with_context(|| format!("writing {}", args.out.display()))?;
    let cv = &head.cross_validation;
    println!(
        "{}: head trained on {} lines of {} in {:.1} s (encoder sha256 {})",
        args.out.display(),
        head.provenance.lines,
        config.corpus.join(" + "),
        started.elapsed().as_secs_f64(),
        &head.provenance.encoder_sha256[..12],
    );
    println!(
        "{}-fold style hit, level 1 / 2 / 3 / all: lexicon {}, encoder {}, combined {}",
        config.folds,
        fmt4(&cv.lexicon),
        fmt4(&cv.encoder),
        fmt4(&cv.combined)
    );
    for f in &head.cross_validation_by_file {
        println!(
            "  {} ({} lines): lexicon {}, encoder {}, combined {}",
            f.file,
            f.lines,
            fmt4(&f.figures.lexicon),
            fmt4(&f.figures.encoder),
            fmt4(&f.figures.combined)
        );
    }
    if drivetune::assets::stale_in_checkout().contains(&"policy/understanding_head.json") {
        println!(
            "the binary still embeds the old head: rebuild (cargo build --release) before \
             `eval understanding` or `train lm --export`"
        );
    }
    Ok(())
}

fn fmt4(v: &[f64; 4]) -> String {
    format!("{:.1} / {:.1} / {:.1} / {:.1}", v[0], v[1], v[2], v[3])
}

#[derive(Serialize)]
struct SetFigures {
    set: String,
    n: usize,
    /// Style hit in %, level 1, 2, 3, all, per reader.
    figures: FoldFigures,
    /// The combination's misses: text, expected, read.
    misses: Vec<(String, Style, Style)>,
}

/// Words that ask how to drive (speed, care, distance, urgency). A Talk2Car
/// command with none of them is counted as navigation, which must read
/// moderate. A measuring rule only, written from the meaning of the words
/// and kept apart from both readers; it counts some navigation with
/// "quick" or "safe" as a request, so the navigation figure is a lower bound
/// on what it measures, not an upper one.
const MANNER_WORDS: [&str; 36] = [
    "slow",
    "slowly",
    "slower",
    "fast",
    "faster",
    "quick",
    "quickly",
    "speed",
    "hurry",
    "rush",
    "careful",
    "carefully",
    "caution",
    "cautious",
    "gentle",
    "gently",
    "easy",
    "accelerate",
    "brake",
    "late",
    "creep",
    "crawl",
    "safe",
    "safely",
    "distance",
    "closer",
    "catch",
    "asap",
    "immediately",
    "gas",
    "floor",
    "sick",
    "hurt",
    "emergency",
    "pregnant",
    "slowdown",
];

fn asks_how_to_drive(text: &str) -> bool {
    drivetune::policy::language::tokenize(text)
        .iter()
        .any(|w| MANNER_WORDS.contains(&w.as_str()))
}

#[derive(Serialize)]
struct Talk2CarFigures {
    commands: usize,
    /// Share of commands read as a style other than moderate, %.
    lexicon: f64,
    encoder: f64,
    combined: f64,
    /// Commands without a word that asks how to drive (navigation).
    navigation: usize,
    /// Share of those read as a style, %.
    navigation_lexicon: f64,
    navigation_encoder: f64,
    navigation_combined: f64,
    /// Commands the combination reads as a style (text, style).
    read_as_style: Vec<(String, Style)>,
}

#[derive(Serialize)]
struct Report {
    encoder: String,
    head_corpus_sha256: Vec<String>,
    cross_validation: FoldFigures,
    cross_validation_by_file: Vec<FileFigures>,
    sets: Vec<SetFigures>,
    talk2car: Option<Talk2CarFigures>,
}

pub fn eval_understanding(args: EvalArgs) -> Result<()> {
    let mut depends = vec!["policy/lexicon.toml", "policy/understanding.toml"];
    if args.head.is_none() {
        depends.push("policy/understanding_head.json");
    }
    super::require_built_from_checkout(Some(&depends), "the evaluation")?;
    let head = match &args.head {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            HeadFile::parse((&p.display().to_string(), &text))?
        }
        None => HeadFile::shipped()?,
    };
    let encoder_path = args
        .encoder
        .clone()
        .unwrap_or_else(MiniLmEmbedder::default_path);
    let u = drivetune::onboard::open_understanding_with(&encoder_path, head)?;
    let lexicon = Lexicon::shipped()?;
    let mut sets = Vec::new();
    let mut lines = String::new();
    for path in &args.instructions {
        let ex = examples(&read_instructions(path)?, 0);
        // Each line read once: the table and the --lines file share it.
        let read = read_lines(&u, &lexicon, &ex)?;
        let r = Readings::of_lines(&read);
        if args.lines.is_some() {
            for line in &read {
                lines.push_str(&serde_json::to_string(line)?);
                lines.push('\n');
            }
        }
        let misses = ex
            .iter()
            .zip(&r.combined)
            .filter(|(e, s)| e.style != **s)
            .map(|(e, s)| (e.text.clone(), e.style, *s))
            .collect();
        sets.push(SetFigures {
            set: path.display().to_string(),
            n: ex.len(),
            figures: FoldFigures::of(&ex, &r),
            misses,
        });
    }
    if let Some(out) = &args.lines {
        std::fs::write(out, &lines).with_context(|| format!("writing {}", out.display()))?;
    }
    let talk2car = match &args.talk2car {
        Some(p) => Some(talk2car(&u, &lexicon, p)?),
        None => None,
    };
    let report = Report {
        encoder: u.encoder_name().to_string(),
        head_corpus_sha256: u.head_file().provenance.corpus_sha256.clone(),
        cross_validation: u.head_file().cross_validation.clone(),
        cross_validation_by_file: u.head_file().cross_validation_by_file.clone(),
        sets,
        talk2car,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    println!(
        "style hit %, level 1 / 2 / 3 / all   (encoder: {})",
        report.encoder
    );
    let row = |set: &str, n: usize, f: &FoldFigures| {
        println!(
            "{set:<44} {n:>5}  {:<26} {:<26} {:<26}",
            fmt4(&f.lexicon),
            fmt4(&f.encoder),
            fmt4(&f.combined)
        );
    };
    println!(
        "{:<44} {:>5}  {:<26} {:<26} {:<26}",
        "set", "n", "lexicon", "encoder", "combined"
    );
    let folds = u.head_file().provenance.config.folds;
    row(
        &format!("{folds}-fold cross-validation (corpus)"),
        u.head_file().provenance.lines,
        &report.cross_validation,
    );
    for f in &report.cross_validation_by_file {
        row(
            &format!("  of which {} (out-of-fold)", f.file),
            f.lines,
            &f.figures,
        );
    }
    for s in &report.sets {
        row(&s.set, s.n, &s.figures);
    }
    if let Some(t) = &report.talk2car {
        println!(
            "Talk2Car commands read as a style: lexicon {:.1} %, encoder {:.1} %, combined {:.1} % (of {})",
            t.lexicon, t.encoder, t.combined, t.commands
        );
        println!(
            "  navigation only (no word that asks how to drive): lexicon {:.1} %, encoder {:.1} %, combined {:.1} % (of {})",
            t.navigation_lexicon, t.navigation_encoder, t.navigation_combined, t.navigation
        );
    }
    Ok(())
}

fn talk2car(u: &Understanding, lexicon: &Lexicon, path: &Path) -> Result<Talk2CarFigures> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let Some(commands) = v.get("commands").and_then(|c| c.as_array()) else {
        bail!("{}: no \"commands\" array", path.display());
    };
    let ex: Vec<Example> = commands
        .iter()
        .filter_map(|c| c.get("command").and_then(|t| t.as_str()))
        .filter(|t| !t.trim().is_empty())
        .map(|t| Example {
            text: t.trim().to_string(),
            scenario: None,
            style: Style::Moderate,
            level: 3,
            group: None,
            source: 0,
        })
        .collect();
    let r = read_all(u, lexicon, &ex)?;
    let (lex, enc, comb) = (r.lexicon, r.encoder, r.combined);
    let share = |v: &[Style]| {
        100.0 * v.iter().filter(|s| **s != Style::Moderate).count() as f64 / v.len().max(1) as f64
    };
    let nav: Vec<usize> = (0..ex.len())
        .filter(|&i| !asks_how_to_drive(&ex[i].text))
        .collect();
    let nav_share = |v: &[Style]| share(&nav.iter().map(|&i| v[i]).collect::<Vec<_>>());
    Ok(Talk2CarFigures {
        commands: ex.len(),
        lexicon: share(&lex),
        encoder: share(&enc),
        combined: share(&comb),
        navigation: nav.len(),
        navigation_lexicon: nav_share(&lex),
        navigation_encoder: nav_share(&enc),
        navigation_combined: nav_share(&comb),
        read_as_style: ex
            .iter()
            .zip(&comb)
            .filter(|(e, s)| **s != Style::Moderate && !asks_how_to_drive(&e.text))
            .map(|(e, s)| (e.text.clone(), *s))
            .collect(),
    })
}
