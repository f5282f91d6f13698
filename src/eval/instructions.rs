//! Instruction sets: JSONL, one object a line:
//! `{"text", "scenario", "style", "level", "weather"}` (`weather` optional).

use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::domain::{ScenarioKind, Style, Weather};
use crate::policy::understanding::Example;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Instruction {
    pub text: String,
    pub scenario: ScenarioKind,
    /// The style a human expects this instruction to produce.
    pub style: Style,
    /// Directness 1 (explicit) to 3 (implicit), as in the paper.
    pub level: u8,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weather: Option<Weather>,
    /// Lines of a training corpus that are variants of one written phrase share
    /// a group, so cross-validation keeps them in one fold.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<u32>,
}

impl Instruction {
    /// The line as the learned reader's training and evaluation see it;
    /// `source` is the index of the corpus file it came from.
    pub fn example(&self, source: usize) -> Example {
        Example {
            text: self.text.clone(),
            scenario: Some(self.scenario),
            style: self.style,
            level: self.level,
            group: self.group,
            source,
        }
    }
}

#[derive(Debug, Error)]
pub enum InstructionError {
    #[error("cannot read instruction file {path}: {source}")]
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
}

pub fn read_instructions(path: &Path) -> Result<Vec<Instruction>, InstructionError> {
    let text = std::fs::read_to_string(path).map_err(|source| InstructionError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse_instructions(&path.display().to_string(), &text)
}

pub fn parse_instructions(path: &str, text: &str) -> Result<Vec<Instruction>, InstructionError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let err = |message: String| InstructionError::Line {
            path: path.to_string(),
            line: line_no,
            message,
        };
        if line.trim().is_empty() {
            continue;
        }
        let ins: Instruction = serde_json::from_str(line).map_err(|e| err(e.to_string()))?;
        if ins.text.trim().is_empty() {
            return Err(err("empty \"text\"".into()));
        }
        if !(1..=3).contains(&ins.level) {
            return Err(err(format!("level {} is not 1, 2 or 3", ins.level)));
        }
        out.push(ins);
    }
    Ok(out)
}

/// Every line of `paths`, in order, as one list.
pub fn read_instruction_files(
    paths: &[std::path::PathBuf],
) -> Result<Vec<Instruction>, InstructionError> {
    let mut all = vec![];
    for path in paths {
        all.extend(read_instructions(path)?);
    }
    Ok(all)
}

/// What makes two requests the same words: case, punctuation and spacing
/// do not count ("The usual way is fine." is "the usual way is fine"). The
/// words are the passenger memory's ([`crate::memory::words`]).
pub fn request_key(text: &str) -> String {
    crate::memory::words(text).join(" ")
}

/// A training corpus without the requests a measured set also holds (same
/// [`request_key`]): a line that is taught cannot also be a test of words
/// the model has not met. Returns what is kept and what was dropped.
pub fn without_repeats_of(
    corpus: Vec<Instruction>,
    measured: &[Instruction],
) -> (Vec<Instruction>, Vec<Instruction>) {
    let measured: std::collections::HashSet<String> =
        measured.iter().map(|m| request_key(&m.text)).collect();
    corpus
        .into_iter()
        .partition(|ins| !measured.contains(&request_key(&ins.text)))
}

/// The learned reader's corpus: each of `files` in order, its lines as
/// [`Example`]s (`source` = the file's index), less every request that one of
/// the `measured` sets repeats (returned second, so training can say what it
/// left out). The reader trains on the dev set on purpose, so `measured`
/// holds only the sets it is judged on without having seen them.
pub fn reader_corpus(
    files: &[std::path::PathBuf],
    measured: &[std::path::PathBuf],
) -> Result<(Vec<Example>, Vec<Instruction>), InstructionError> {
    let held = read_instruction_files(measured)?;
    let mut examples = vec![];
    let mut dropped = vec![];
    for (source, path) in files.iter().enumerate() {
        let (kept, repeats) = without_repeats_of(read_instructions(path)?, &held);
        examples.extend(kept.iter().map(|i| i.example(source)));
        dropped.extend(repeats);
    }
    Ok((examples, dropped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assets;

    fn line(text: &str) -> Instruction {
        Instruction {
            text: text.into(),
            scenario: ScenarioKind::LeftTurn,
            style: Style::Moderate,
            level: 2,
            weather: None,
            group: None,
        }
    }

    #[test]
    fn a_repeat_differs_only_in_case_punctuation_and_spacing() {
        assert_eq!(
            request_key("The usual way is fine."),
            "the usual way is fine"
        );
        assert_eq!(
            request_key("  the USUAL  way, is fine"),
            "the usual way is fine"
        );
        assert_eq!(request_key("Don’t rush!"), "don't rush");
        assert_ne!(request_key("don't rush"), request_key("do rush"));
        let corpus = vec![
            line("The usual way is fine."),
            line("the usual way is fine, thanks"),
            line("Turn gently"),
        ];
        let measured = [line("the usual way is fine"), line("turn gently please")];
        let (kept, dropped) = without_repeats_of(corpus, &measured);
        let texts = |v: &[Instruction]| v.iter().map(|i| i.text.clone()).collect::<Vec<_>>();
        assert_eq!(
            texts(&kept),
            ["the usual way is fine, thanks", "Turn gently"]
        );
        assert_eq!(texts(&dropped), ["The usual way is fine."]);
    }

    /// The sets written to measure words nobody tuned for (fresh22 onward)
    /// repeat no request of any other instruction file, so no corpus can
    /// teach them by accident.
    #[test]
    fn the_unseen_sets_repeat_no_other_file() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/instructions");
        let mut sets = vec![];
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_stem().unwrap().to_string_lossy().to_string();
            sets.push((name, read_instructions(&path).unwrap()));
        }
        let unseen = |name: &str| {
            name.strip_prefix("fresh")
                .and_then(|n| n.parse::<u32>().ok())
                .is_some_and(|n| n >= 22)
        };
        let mut checked = 0;
        for (name, set) in sets.iter().filter(|(n, _)| unseen(n)) {
            checked += 1;
            let others: Vec<Instruction> = sets
                .iter()
                .filter(|(n, _)| n != name)
                .flat_map(|(_, s)| s.clone())
                .collect();
            let (_, repeats) = without_repeats_of(set.clone(), &others);
            let texts: Vec<&str> = repeats.iter().map(|i| i.text.as_str()).collect();
            assert!(texts.is_empty(), "{name} repeats other files: {texts:?}");
        }
        assert!(checked >= 2, "the unseen sets are missing");
    }

    #[test]
    fn shipped_dev_set_covers_every_scenario_and_level() {
        let set =
            parse_instructions(assets::DEV_INSTRUCTIONS.0, assets::DEV_INSTRUCTIONS.1).unwrap();
        for sc in ScenarioKind::ALL {
            let of = |lvl| {
                set.iter()
                    .filter(|i| i.scenario == sc && i.level == lvl)
                    .count()
            };
            assert!(of(1) + of(2) + of(3) >= 10, "{sc}");
            assert!(of(1) > 0 && of(2) > 0 && of(3) > 0, "{sc}");
        }
    }

    #[test]
    fn bad_lines_name_the_line() {
        let text = "{\"text\":\"go\",\"scenario\":\"left_turn\",\"style\":\"aggressive\",\"level\":1}\n\n{\"text\":\"x\",\"scenario\":\"moon\",\"style\":\"moderate\",\"level\":1}";
        let e = parse_instructions("f.jsonl", text).unwrap_err().to_string();
        assert!(e.starts_with("f.jsonl:3:") && e.contains("moon"), "{e}");
        let e = parse_instructions(
            "f.jsonl",
            "{\"text\":\"x\",\"scenario\":\"left_turn\",\"style\":\"wild\",\"level\":1}",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("f.jsonl:1"), "{e}");
        let e = parse_instructions("f.jsonl", "not json")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f.jsonl:1"));
        let e = parse_instructions(
            "f.jsonl",
            "{\"text\":\" \",\"scenario\":\"left_turn\",\"style\":\"moderate\",\"level\":4}",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("empty"));
    }
}
