//! Fine-tuning data in the paper's shape: each scene paired with aggressive,
//! moderate and conservative instructions and their action matrices, written
//! as chat conversations (system S, user = image + instruction, assistant =
//! the JSON answer) that common VLM fine-tuning tools read.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use super::Instruction;
use crate::domain::{ScenarioKind, Weather};
use crate::llm::OutputMode;
use crate::policy::{ActionMatrix, BuiltinModel, Envelope, PolicyInput, decide, system_message};
use crate::scene::SceneDescription;

/// One shipped frame: its path (as the training tool will see it) and what it shows.
pub struct Frame {
    pub image: String,
    pub scenario: ScenarioKind,
    pub weather: Weather,
}

/// The shipped synthetic frames, `assets/scenes/synthetic_<scenario>_<weather>.jpg`.
pub fn shipped_frames() -> Vec<Frame> {
    let mut out = vec![];
    for s in ScenarioKind::ALL {
        for w in Weather::ALL {
            out.push(Frame {
                image: format!("assets/scenes/synthetic_{s}_{w}.jpg"),
                scenario: s,
                weather: w,
            });
        }
    }
    out
}

/// Up to `n` examples: every frame with every instruction of its scenario,
/// interleaved so that any prefix covers all frames. The answer is the
/// teacher's decision (the built-in model, through the envelope) with the
/// style the instruction is labelled with: where the teacher disagrees with
/// the label, the label's style placement is used instead, so the data
/// teaches the labels.
pub fn examples(
    frames: &[Frame],
    instructions: &[Instruction],
    teacher: &BuiltinModel,
    envelope: &Envelope,
    mode: OutputMode,
    n: usize,
) -> Vec<Value> {
    let per_frame: Vec<Vec<&Instruction>> = frames
        .iter()
        .map(|f| {
            instructions
                .iter()
                .filter(|i| i.scenario == f.scenario)
                .collect()
        })
        .collect();
    let longest = per_frame.iter().map(Vec::len).max().unwrap_or(0);
    let mut out = vec![];
    'rounds: for round in 0..longest {
        for (f, list) in frames.iter().zip(&per_frame) {
            if out.len() >= n {
                break 'rounds;
            }
            let Some(ins) = list.get(round) else { continue };
            let scene = SceneDescription::from_weather(f.weather);
            let sys = system_message(
                envelope.ranges(),
                "passenger",
                Some(f.scenario),
                &scene.text,
            );
            let Some((matrix, reasoning)) = labelled_answer(teacher, envelope, ins, f.weather)
            else {
                continue;
            };
            let answer = match mode {
                OutputMode::Full => json!({
                    "reasoning": reasoning, "scene_description": scene.text,
                    "style": ins.style, "matrix": matrix,
                }),
                OutputMode::Style => json!({"reasoning": reasoning, "style": ins.style}),
                OutputMode::Compact => json!(crate::llm::compact_answer(ins.style, &matrix)),
            };
            out.push(json!({
                "messages": [
                    {"role": "system", "content": sys},
                    {"role": "user", "content": [
                        {"type": "image", "image": f.image},
                        {"type": "text", "text": ins.text},
                    ]},
                    {"role": "assistant", "content": answer.to_string()},
                ],
                "images": [f.image],
                "meta": {"scenario": f.scenario, "weather": f.weather.to_string(),
                         "level": ins.level, "style": ins.style},
            }));
        }
    }
    out
}

/// What the data teaches for one instruction in one weather: the teacher's
/// decision (the built-in model, through the envelope) where it agrees with
/// the instruction's label, else the label's style where the teacher places
/// that style in this scenario and weather (`BuiltinModel::placed`, through
/// the envelope), so the data teaches the labels with one matrix per style
/// and scene. Until session 44 a misread request was taught its style band's
/// middle instead, a second matrix per style that the adapter then wrote for
/// phrasing it found hard: in the acceleration the stiffest of the aggressive
/// band (Kp 2.00 against the placement's 1.55), 12 to 15 points of driving
/// score lost on such a trip in fog or snow. `None` when the teacher fails.
pub fn labelled_answer(
    teacher: &BuiltinModel,
    envelope: &Envelope,
    ins: &Instruction,
    weather: Weather,
) -> Option<(ActionMatrix, String)> {
    let scene = SceneDescription::from_weather(weather);
    let sys = system_message(
        envelope.ranges(),
        "passenger",
        Some(ins.scenario),
        &scene.text,
    );
    let input = PolicyInput {
        instruction: &ins.text,
        system_message: &sys,
        frame: None,
        scene_hint: Some(scene.clone()),
        history: &[],
        scenario: Some(ins.scenario),
    };
    let d = decide(
        teacher,
        envelope,
        &envelope.ranges().default_matrix(),
        &input,
    )
    .ok()?;
    Some(if d.style == ins.style {
        (d.matrix, d.reasoning)
    } else {
        let placed = teacher.placed(ins.style, Some(ins.scenario), &scene);
        (
            envelope
                .apply(&envelope.ranges().default_matrix(), &placed)
                .matrix,
            format!("The passenger's words call for a {} ride.", ins.style),
        )
    })
}

/// What the fine-tuned model was taught for one request of its corpus: the
/// weather it was shown and the compact answer (the label's style, the
/// teacher's matrix). Pinned in `assets/llm/taught_answers.jsonl`, so that a
/// change to the built-in model does not silently change what the shipped
/// adapter claims to have been trained on; `drivetune train lm --pin` writes
/// the file afresh from today's teacher, and then the adapter is retrained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaughtAnswer {
    pub instruction: String,
    pub scenario: ScenarioKind,
    pub weather: Weather,
    pub answer: String,
}

#[derive(Debug, thiserror::Error)]
pub enum TaughtError {
    #[error("cannot read the taught answers {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    #[error(
        "the taught answers no longer match the corpus at request {index} ({found}): \
         the corpus changed since they were pinned; run `drivetune train lm --pin` \
         and retrain the adapter"
    )]
    Stale { index: usize, found: String },
    #[error("the teacher could not decide \"{0}\"")]
    Teacher(String),
}

/// The fine-tune's corpus as `drivetune train lm --export` teaches it: the
/// `files` in order, less every request that one of the `measured` sets
/// repeats (returned second, so the export can say what it left out).
pub fn tuned_corpus(
    files: &[std::path::PathBuf],
    measured: &[std::path::PathBuf],
) -> Result<(Vec<Instruction>, Vec<Instruction>), super::InstructionError> {
    Ok(super::without_repeats_of(
        super::read_instruction_files(files)?,
        &super::read_instruction_files(measured)?,
    ))
}

/// Today's teacher's answer to every request, in order, each shown one of
/// the five weathers in turn (so every scenario meets all five).
pub fn taught_answers(
    teacher: &BuiltinModel,
    envelope: &Envelope,
    instructions: &[Instruction],
) -> Result<Vec<TaughtAnswer>, TaughtError> {
    instructions
        .iter()
        .enumerate()
        .map(|(n, ins)| {
            let weather = Weather::ALL[n % Weather::ALL.len()];
            let (matrix, _) = labelled_answer(teacher, envelope, ins, weather)
                .ok_or_else(|| TaughtError::Teacher(ins.text.clone()))?;
            Ok(TaughtAnswer {
                instruction: ins.text.clone(),
                scenario: ins.scenario,
                weather,
                answer: crate::llm::compact_answer(ins.style, &matrix),
            })
        })
        .collect()
}

/// Reads pinned answers and checks them against the corpus they were taught
/// from: one per request, in order, each a well-formed compact answer of the
/// request's labelled style whose matrix lies inside the envelope.
pub fn read_taught_answers(
    path: &std::path::Path,
    instructions: &[Instruction],
    envelope: &Envelope,
) -> Result<Vec<TaughtAnswer>, TaughtError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| TaughtError::Read {
        path: shown.clone(),
        source,
    })?;
    let mut out = Vec::with_capacity(instructions.len());
    let lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    // `i` counts requests, `line_no` the file's lines (blank ones included).
    for (i, (line_no, line)) in lines.enumerate() {
        let err = |message: String| TaughtError::Line {
            path: shown.clone(),
            line: line_no + 1,
            message,
        };
        let taught: TaughtAnswer = serde_json::from_str(line).map_err(|e| err(e.to_string()))?;
        let ins = instructions.get(i).ok_or_else(|| TaughtError::Stale {
            index: i + 1,
            found: "an answer past the corpus's end".into(),
        })?;
        if ins.text != taught.instruction || ins.scenario != taught.scenario {
            return Err(TaughtError::Stale {
                index: i + 1,
                found: format!("\"{}\" in {}", ins.text, ins.scenario),
            });
        }
        let (style, matrix) =
            crate::llm::parse_compact_answer(&taught.answer).map_err(|e| err(e.to_string()))?;
        if style != ins.style {
            return Err(err(format!("answer style {style}, label {}", ins.style)));
        }
        if !envelope.contains(&matrix) {
            return Err(err(format!(
                "'{}' lies outside the envelope",
                taught.answer
            )));
        }
        out.push(taught);
    }
    if out.len() != instructions.len() {
        return Err(TaughtError::Stale {
            index: out.len() + 1,
            found: format!("the corpus has {} requests", instructions.len()),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::BuiltinModel;

    #[test]
    fn examples_cover_every_frame_and_teach_the_labels() {
        let text = crate::assets::DEV_INSTRUCTIONS.1;
        let ins = crate::eval::parse_instructions("dev", text).unwrap();
        let env = Envelope::shipped().unwrap();
        let frames = shipped_frames();
        let ex = examples(
            &frames,
            &ins,
            &BuiltinModel::shipped().unwrap(),
            &env,
            OutputMode::Full,
            45,
        );
        assert_eq!(ex.len(), 45);
        let images: std::collections::BTreeSet<_> = ex
            .iter()
            .map(|e| e["images"][0].as_str().unwrap().to_string())
            .collect();
        assert_eq!(images.len(), 15, "the first 45 cover all 15 frames");
        for e in &ex {
            assert!(
                std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join(e["images"][0].as_str().unwrap())
                    .exists()
            );
            let answer: Value =
                serde_json::from_str(e["messages"][2]["content"].as_str().unwrap()).unwrap();
            assert_eq!(answer["style"], e["meta"]["style"]);
            let m: crate::policy::ActionMatrix =
                serde_json::from_value(answer["matrix"].clone()).unwrap();
            assert!(env.contains(&m));
        }
        // Asking for more than exist gives all of them, once.
        let all = examples(
            &frames,
            &ins,
            &BuiltinModel::shipped().unwrap(),
            &env,
            OutputMode::Style,
            1_000_000,
        );
        let expected: usize = frames
            .iter()
            .map(|f| ins.iter().filter(|i| i.scenario == f.scenario).count())
            .sum();
        assert_eq!(all.len(), expected);
    }

    /// The fine-tune's corpus, as `drivetune train lm --export` reads it.
    fn corpus() -> Vec<Instruction> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let cfg = crate::llm::LlmConfig::shipped().unwrap();
        assert!(!cfg.tuned_corpus.is_empty());
        assert!(!cfg.measured_sets.is_empty());
        let paths = |files: &[String]| files.iter().map(|f| root.join(f)).collect::<Vec<_>>();
        let (kept, dropped) =
            tuned_corpus(&paths(&cfg.tuned_corpus), &paths(&cfg.measured_sets)).unwrap();
        // Session 36: ten requests of the corpus repeated the dev or the
        // sealed set; a new repeat would move the pinned answers.
        assert_eq!(dropped.len(), 10, "{dropped:?}");
        kept
    }

    fn pinned() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/llm/taught_answers.jsonl")
    }

    /// The shipped adapter was taught the pinned answers; the teacher may
    /// move on (a reader fix) without a retrain only while it still agrees
    /// with nearly all of them. Our choice: 5 % of the corpus re-taught is
    /// where a retrain is due (`drivetune train lm --pin`, then
    /// `scripts/train_lm.py`).
    #[test]
    fn the_pinned_answers_fit_the_corpus_and_todays_teacher() {
        let env = Envelope::shipped().unwrap();
        let corpus = corpus();
        let taught = read_taught_answers(&pinned(), &corpus, &env).unwrap();
        let today = taught_answers(&BuiltinModel::shipped().unwrap(), &env, &corpus).unwrap();
        let changed = taught.iter().zip(&today).filter(|(a, b)| a != b).count();
        eprintln!(
            "{changed} of {} taught answers differ from today's teacher",
            corpus.len()
        );
        assert!(
            changed * 20 <= corpus.len(),
            "{changed} of {} taught answers differ from today's teacher: pin and retrain",
            corpus.len()
        );
    }

    /// A request the teacher misreads is taught its label's style where the
    /// teacher places that style in the scene, so no taught answer of a
    /// stronger style is its band's middle, the stiffest aggressive matrix of
    /// the acceleration (Kp 2.00) the adapter wrote for hard phrasing until
    /// session 44; and the misread lines' answers are the teacher's placement.
    #[test]
    fn misread_requests_are_taught_the_teachers_placement() {
        use crate::policy::Style;
        let env = Envelope::shipped().unwrap();
        let corpus = corpus();
        let taught = read_taught_answers(&pinned(), &corpus, &env).unwrap();
        let teacher = BuiltinModel::shipped().unwrap();
        let mut misread = 0;
        for (ins, t) in corpus.iter().zip(&taught) {
            let (style, m) = crate::llm::parse_compact_answer(&t.answer).unwrap();
            if style != Style::Moderate {
                let middle = env.ranges().style_matrix(style, Some(ins.scenario), 0.5);
                let shown = crate::llm::compact_answer(style, &middle);
                assert_ne!(
                    t.answer, shown,
                    "{:?} is taught its band's middle",
                    ins.text
                );
            }
            let scene = SceneDescription::from_weather(t.weather);
            let placed = teacher.placed(style, Some(ins.scenario), &scene);
            if crate::llm::compact_answer(style, &placed) == t.answer {
                misread += 1;
            }
            assert!(env.contains(&m));
        }
        // About a fifth of the corpus is read otherwise by the lexicon alone.
        assert!(misread * 10 >= corpus.len(), "{misread}");
    }

    #[test]
    fn stale_or_wrong_taught_answers_are_refused_with_where() {
        let env = Envelope::shipped().unwrap();
        let mut corpus = corpus();
        let dir = tempfile::tempdir().unwrap();
        // The corpus lost its first request since the answers were pinned.
        corpus.remove(0);
        let e = read_taught_answers(&pinned(), &corpus, &env).unwrap_err();
        assert!(matches!(e, TaughtError::Stale { index: 1, .. }), "{e}");
        assert!(e.to_string().contains("--pin"), "{e}");
        // A style other than the label's, and a matrix outside the envelope.
        let corpus = self::corpus();
        let text = std::fs::read_to_string(pinned()).unwrap();
        let first: TaughtAnswer = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        let other = if corpus[0].style == crate::policy::Style::Aggressive {
            "conservative"
        } else {
            "aggressive"
        };
        let numbers = first.answer.split_once(' ').unwrap().1.to_string();
        for (answer, says) in [
            (format!("{other} {numbers}"), "label"),
            (
                format!("{} 99.00 0.10 0.10 1.00 0.10 1.00", corpus[0].style),
                "envelope",
            ),
            ("moderate 1.0".to_string(), "no ki"),
        ] {
            let bad = TaughtAnswer {
                answer,
                ..first.clone()
            };
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            lines[0] = serde_json::to_string(&bad).unwrap();
            let path = dir.path().join("taught.jsonl");
            std::fs::write(&path, lines.join("\n")).unwrap();
            let e = read_taught_answers(&path, &corpus, &env).unwrap_err();
            assert!(matches!(e, TaughtError::Line { line: 1, .. }), "{e}");
            assert!(e.to_string().contains(says), "{e}");
        }
        let e = read_taught_answers(&dir.path().join("absent.jsonl"), &corpus, &env).unwrap_err();
        assert!(e.to_string().contains("absent.jsonl"), "{e}");
    }
}
