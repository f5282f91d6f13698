//! The fine-tuned model's own format. The zero-shot model needs the paper's
//! long system message (~900 tokens: the task, the ranges, the bands); the
//! model trained by `scripts/train_lm.py` learned all that from examples, so
//! it reads a short prompt — the scenario, the road and the passenger's words
//! — and answers in one line: the style and the six numbers,
//! `aggressive 1.90 0.28 0.18 2.40 0.55 0.50`. About 35 answer tokens
//! instead of ~150, so a matrix decodes well inside the 2 s budget.
//!
//! The training examples are written from these same functions
//! (`drivetune train lm --export`), so what the model was taught and what
//! the car asks it cannot drift apart.

use std::fmt::Write as _;

use super::answer::AnswerError;
use crate::assets;
use crate::policy::{ActionMatrix, Param, PolicyInput, Style};
use crate::scene::SceneDescription;

/// The short system message (assets/prompts/compact.md).
pub(crate) fn system() -> &'static str {
    assets::COMPACT_PROMPT.1.trim()
}

/// The user turn: scenario, road, the passenger's similar past trips, and
/// the words.
pub(crate) fn user(input: &PolicyInput<'_>, scene: &SceneDescription, instruction: &str) -> String {
    let scenario = input
        .scenario
        .map_or("driving".to_string(), |s| s.to_string().replace('_', " "));
    let mut text = format!("Scenario: {scenario}. Road: {}.\n", scene.text);
    for h in input.history.iter().take(3) {
        let _ = writeln!(
            text,
            "Before: \"{}\" ->{}{}",
            h.instruction,
            numbers(&h.matrix),
            h.rating.map_or(String::new(), |r| format!(", rated {r}/5")),
        );
    }
    let _ = write!(text, "Passenger: \"{instruction}\"");
    text
}

/// The answer as the model writes it: the style, then kp ki kd w_lat
/// w_heading w_steer with two decimals.
pub fn answer_text(style: Style, m: &ActionMatrix) -> String {
    format!("{style}{}", numbers(m))
}

/// " kp ki kd w_lat w_heading w_steer", two decimals each.
fn numbers(m: &ActionMatrix) -> String {
    let mut s = String::new();
    for p in Param::ALL {
        let _ = write!(s, " {:.2}", m.get(p).max(0.0));
    }
    s
}

/// GBNF of the compact answer: every number non-negative with two decimals,
/// below 100 (the widest range, w_steer's, ends at 10).
pub(crate) const GRAMMAR: &str = r#"root ::= style " " num " " num " " num " " num " " num " " num
style ::= "conservative" | "moderate" | "aggressive"
num ::= [0-9] [0-9]? "." [0-9] [0-9]
"#;

/// Parses a compact answer; anything but a style and six finite numbers is
/// an error (the grammar makes that rare; the envelope still clamps).
pub(crate) fn parse(text: &str) -> Result<(Style, ActionMatrix), AnswerError> {
    let mut words = text.split_whitespace();
    let bad = |why: &str| AnswerError::Json(format!("compact answer '{text}': {why}"));
    let style: Style = words
        .next()
        .ok_or_else(|| bad("empty"))?
        .parse()
        .map_err(|e: String| bad(&e))?;
    let mut values = [0.0_f64; 6];
    for (slot, p) in values.iter_mut().zip(Param::ALL) {
        *slot = words
            .next()
            .ok_or_else(|| bad(&format!("no {}", p.name())))?
            .parse()
            .map_err(|_| bad(&format!("{} is not a number", p.name())))?;
        if !slot.is_finite() {
            return Err(AnswerError::NonFinite(p.name()));
        }
    }
    if words.next().is_some() {
        return Err(bad("more than a style and six numbers"));
    }
    Ok((style, ActionMatrix::from_fn(|p| values[p as usize])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::ScenarioKind;
    use crate::policy::Ranges;

    #[test]
    fn an_answer_round_trips_and_bad_ones_are_errors() {
        let r = Ranges::shipped().unwrap();
        let m = r.style_matrix(Style::Aggressive, Some(ScenarioKind::LeftTurn), 0.5);
        let text = answer_text(Style::Aggressive, &m);
        let (s, back) = parse(&text).unwrap();
        assert_eq!(s, Style::Aggressive);
        for p in Param::ALL {
            // two decimals: at most half a hundredth off (and float error)
            assert!((back.get(p) - m.get(p)).abs() <= 0.005 + 1e-9, "{p:?}");
        }
        for bad in [
            "",
            "fast 1 2 3 4 5 6",
            "moderate 1.00 0.10",
            "moderate 1.00 0.10 0.05 1.00 0.20 x",
            "moderate 1 2 3 4 5 6 7",
            "moderate NaN 0.10 0.05 1.00 0.20 1.00",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
    }
}
