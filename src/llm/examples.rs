//! Few-shot retrieval: the labelled requests of the training corpus nearest
//! to the passenger's words, shown in the prompt as how such requests read
//! ("Labelled: "Take it easy on the bends" -> conservative"). The zero-shot
//! model gets what it cannot know from the system message alone; whether
//! the fine-tuned one gains too is measured, not assumed (README, "The
//! fine-tuned model").

use crate::assets;
use crate::domain::ScenarioKind;
use crate::eval::{Instruction, parse_instructions};
use crate::memory::{Embedder, HashEmbedder, cosine};

/// The corpus, embedded once: hashed word and character n-grams (the
/// memory's built-in embedder), so loading costs milliseconds and no model.
pub(crate) struct FewShot {
    embedder: HashEmbedder,
    examples: Vec<(Instruction, Vec<f32>)>,
}

impl FewShot {
    /// The shipped training corpus (assets/instructions/train.jsonl).
    pub fn shipped() -> Result<FewShot, String> {
        let embedder = HashEmbedder::shipped().map_err(|e| e.to_string())?;
        FewShot::from_jsonl(assets::TRAIN_CORPUS.0, assets::TRAIN_CORPUS.1, embedder)
    }

    fn from_jsonl(path: &str, text: &str, embedder: HashEmbedder) -> Result<FewShot, String> {
        let examples = parse_instructions(path, text)
            .map_err(|e| e.to_string())?
            .into_iter()
            .map(|ins| {
                let v = embedder.embed(&ins.text).map_err(|e| e.to_string())?;
                Ok((ins, v))
            })
            .collect::<Result<_, String>>()?;
        Ok(FewShot { embedder, examples })
    }

    /// The `k` examples most like `request`, most alike first; in the
    /// request's scenario when it has one (the same words ask different
    /// things of a turn and of a launch).
    pub fn nearest(
        &self,
        request: &str,
        scenario: Option<ScenarioKind>,
        k: usize,
    ) -> Vec<&Instruction> {
        let Ok(q) = self.embedder.embed(request) else {
            return vec![];
        };
        let mut scored: Vec<(f32, &Instruction)> = self
            .examples
            .iter()
            .filter(|(e, _)| scenario.is_none_or(|s| e.scenario == s))
            .map(|(e, v)| (cosine(v, &q), e))
            .filter(|(score, _)| *score > 0.0)
            .collect();
        scored.sort_by(|a, b| b.0.total_cmp(&a.0));
        scored.into_iter().take(k).map(|(_, e)| e).collect()
    }
}

/// The prompt's lines for these examples.
pub(crate) fn lines(examples: &[&Instruction]) -> String {
    examples
        .iter()
        .map(|e| format!("Labelled: \"{}\" -> {}\n", e.text, e.style))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Style;

    #[test]
    fn the_nearest_labelled_requests_come_from_the_same_scenario() {
        let fs = FewShot::shipped().unwrap();
        assert!(fs.examples.len() >= 3000);
        let near = fs.nearest(
            "please take the bend slowly",
            Some(ScenarioKind::LeftTurn),
            3,
        );
        assert_eq!(near.len(), 3);
        assert!(near.iter().all(|e| e.scenario == ScenarioKind::LeftTurn));
        // The closest reads the way the request does.
        assert_eq!(near[0].style, Style::Conservative, "{near:?}");
        let text = lines(&near);
        assert_eq!(text.lines().count(), 3);
        assert!(text.starts_with("Labelled: \"") && text.contains("\" -> conservative"));
        // Nothing in common with any line: no example rather than a random one.
        assert!(fs.nearest("", None, 3).is_empty());
    }

    #[test]
    fn a_bad_corpus_line_is_named() {
        let e = FewShot::from_jsonl(
            "corpus.jsonl",
            "{\"text\": 1}\n",
            HashEmbedder::shipped().unwrap(),
        )
        .err()
        .unwrap();
        assert!(e.starts_with("corpus.jsonl:1:"), "{e}");
    }
}
