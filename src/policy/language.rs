//! Reading an instruction: which style it asks for and how strongly, from a
//! lexicon of word families with negation, hedges and intensifiers
//! (`assets/policy/lexicon.toml`).

use std::collections::{BTreeMap, HashSet};

use serde::{Deserialize, Serialize};

use super::Style;
use crate::assets::{self, AssetError};
use crate::domain::Weather;

/// One word of a pattern: exact, or a family ("hurr*").
#[derive(Debug, Clone)]
enum WordPattern {
    Exact(String),
    Prefix(String),
}

impl WordPattern {
    fn matches(&self, token: &str) -> bool {
        match self {
            WordPattern::Exact(w) => token == w,
            WordPattern::Prefix(p) => token.starts_with(p.as_str()),
        }
    }
}

#[derive(Debug, Clone)]
struct Pattern {
    words: Vec<WordPattern>,
}

impl Pattern {
    fn parse(text: &str) -> Pattern {
        let words = tokenize(text)
            .into_iter()
            .map(|w| match w.strip_suffix('*') {
                Some(p) => WordPattern::Prefix(p.to_string()),
                None => WordPattern::Exact(w),
            })
            .collect();
        Pattern { words }
    }

    fn prefixes(&self) -> usize {
        self.words
            .iter()
            .filter(|w| matches!(w, WordPattern::Prefix(_)))
            .count()
    }

    fn matches_at(&self, tokens: &[String], i: usize) -> bool {
        !self.words.is_empty()
            && i + self.words.len() <= tokens.len()
            && self
                .words
                .iter()
                .zip(&tokens[i..])
                .all(|(p, t)| p.matches(t))
    }
}

/// A comma, full stop or the like (tokenised as `|`) or "but": where a
/// negator's reach ends.
fn ends_clause(token: &str) -> bool {
    token == "|" || token == "but"
}

/// Lower-case words; letters, digits, apostrophes and a trailing `*` survive.
/// Clause breaks (`,.;:!?`) become a `|` token: negation does not reach across them.
pub fn tokenize(text: &str) -> Vec<String> {
    text.to_lowercase()
        .replace(['\u{2019}', '\u{2018}'], "'")
        .replace([',', '.', ';', ':', '!', '?'], " | ")
        .split(|c: char| !(c.is_alphanumeric() || c == '\'' || c == '*' || c == '|'))
        .filter(|w| !w.is_empty())
        .map(|w| w.trim_matches('\'').to_string())
        .filter(|w| !w.is_empty())
        .collect()
}

#[derive(Debug, Deserialize)]
struct LexiconFile {
    negation_window: usize,
    negation_factor: f64,
    hedge_factor: f64,
    intensifier_factor: f64,
    too_factor: f64,
    complaint_markers: Vec<String>,
    ceasing_negators: Vec<String>,
    aggressive_threshold: f64,
    conservative_threshold: f64,
    two_sided_ratio: f64,
    negators: Vec<String>,
    hedges: Vec<String>,
    intensifiers: Vec<String>,
    moderate_weight: f64,
    moderate: Vec<String>,
    navigation: Vec<String>,
    cues: BTreeMap<String, f64>,
    intent: BTreeMap<String, f64>,
    feedback: FeedbackWords,
    weather: WeatherShifts,
    history: HistoryShift,
}

#[derive(Debug, Deserialize)]
struct FeedbackWords {
    too_aggressive: Vec<String>,
    too_timid: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
pub(crate) struct WeatherShifts {
    pub sunny: f64,
    pub rain: f64,
    pub fog: f64,
    pub snow: f64,
    pub night: f64,
    pub low_visibility_per_10m: f64,
}

impl WeatherShifts {
    pub fn get(&self, w: Weather) -> f64 {
        match w {
            Weather::Sunny => self.sunny,
            Weather::Rain => self.rain,
            Weather::Fog => self.fog,
            Weather::Snow => self.snow,
            Weather::Night => self.night,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
pub(crate) struct HistoryShift {
    pub per_complaint: f64,
    pub complaint_rating: u8,
}

/// A cue found in the text, with the weight it contributed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CueHit {
    pub cue: String,
    pub weight: f64,
    pub negated: bool,
}

/// What the instruction asks for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reading {
    pub style: Style,
    /// Sum of cue weights: > 0 towards aggressive, < 0 towards conservative.
    pub score: f64,
    /// Count of "ordinary" cues ("as usual", "normal").
    pub ordinary: f64,
    pub cues: Vec<CueHit>,
    /// Words recognised at all (0 = the text said nothing we understand).
    pub recognised: usize,
    /// The text tells the car where to go ("park behind", "pick her up"):
    /// not a cue (it moves neither the style nor the score), a hint the
    /// learned reader's combiner weighs.
    pub navigation: bool,
}

/// How much the cues push firmer and how much gentler (both >= 0).
fn sides(hits: &[CueHit]) -> (f64, f64) {
    let firmer = hits.iter().map(|h| h.weight.max(0.0)).sum();
    let gentler = hits.iter().map(|h| (-h.weight).max(0.0)).sum();
    (firmer, gentler)
}

impl Reading {
    /// The weight of the cues pushing firmer and of those pushing gentler.
    pub fn sides(&self) -> (f64, f64) {
        sides(&self.cues)
    }
}

/// Direction a post-trip comment asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Complaint {
    TooAggressive,
    TooTimid,
}

pub struct Lexicon {
    file: LexiconFile,
    cues: Vec<(Pattern, f64, bool)>,
    moderate: Vec<Pattern>,
    navigation: Vec<Pattern>,
    negators: HashSet<String>,
    hedges: HashSet<String>,
    intensifiers: HashSet<String>,
    complaint_markers: Vec<Vec<String>>,
    ceasing_negators: HashSet<String>,
    too_aggressive: Vec<Pattern>,
    too_timid: Vec<Pattern>,
}

impl Lexicon {
    pub fn shipped() -> Result<Lexicon, AssetError> {
        Lexicon::parse(assets::LEXICON)
    }

    pub fn parse(asset: (&str, &str)) -> Result<Lexicon, AssetError> {
        let file: LexiconFile = assets::parse_toml(asset)?;
        if !(file.two_sided_ratio > 0.0 && file.two_sided_ratio <= 1.0) {
            return Err(AssetError::Invalid {
                path: asset.0.into(),
                message: "two_sided_ratio must be in (0, 1]".into(),
            });
        }
        if file.aggressive_threshold <= 0.0 || file.conservative_threshold >= 0.0 {
            return Err(AssetError::Invalid {
                path: asset.0.into(),
                message: "aggressive_threshold must be > 0 and conservative_threshold < 0".into(),
            });
        }
        let mut cues: Vec<(Pattern, f64, bool)> = file
            .cues
            .iter()
            .map(|(k, w)| (Pattern::parse(k), *w, true))
            .chain(
                file.intent
                    .iter()
                    .map(|(k, w)| (Pattern::parse(k), *w, false)),
            )
            .collect();
        // Longest phrases first, so "no rush" wins over "rush"; at equal length
        // exact words before families, so "slowpoke" wins over "slow*".
        cues.sort_by_key(|c| (std::cmp::Reverse(c.0.words.len()), c.0.prefixes()));
        let mut moderate: Vec<Pattern> = file.moderate.iter().map(|m| Pattern::parse(m)).collect();
        moderate.sort_by_key(|p| std::cmp::Reverse(p.words.len()));
        let set = |v: &[String]| v.iter().flat_map(|w| tokenize(w)).collect::<HashSet<_>>();
        Ok(Lexicon {
            negators: set(&file.negators),
            hedges: set(&file.hedges),
            intensifiers: set(&file.intensifiers),
            complaint_markers: file
                .complaint_markers
                .iter()
                .map(|m| tokenize(m))
                .filter(|m| !m.is_empty())
                .collect(),
            ceasing_negators: set(&file.ceasing_negators),
            too_aggressive: file
                .feedback
                .too_aggressive
                .iter()
                .map(|w| Pattern::parse(w))
                .collect(),
            too_timid: file
                .feedback
                .too_timid
                .iter()
                .map(|w| Pattern::parse(w))
                .collect(),
            cues,
            moderate,
            navigation: file.navigation.iter().map(|w| Pattern::parse(w)).collect(),
            file,
        })
    }

    pub(crate) fn weather_shifts(&self) -> &WeatherShifts {
        &self.file.weather
    }

    pub(crate) fn history_shift(&self) -> &HistoryShift {
        &self.file.history
    }

    /// A negator within the window before `i`, not already spent on an earlier
    /// cue (`floor` = where the previous cue ended).
    fn negated_before(&self, tokens: &[String], i: usize, floor: usize) -> bool {
        let from = i
            .saturating_sub(self.file.negation_window)
            .max(floor.min(i));
        let mut crossed_and = false;
        for t in tokens[from..i].iter().rev() {
            if ends_clause(t) {
                return false;
            }
            crossed_and |= t == "and";
            if self.negators.contains(t) || t.ends_with("n't") {
                // "Stop pussyfooting and get going": what is stopped ends at
                // the "and"; the request after it stands.
                return !(crossed_and && self.ceasing_negators.contains(t));
            }
        }
        false
    }

    /// A complaint marker ("too", "why so") right before the cue at `i`.
    fn complaint_before(&self, tokens: &[String], i: usize) -> bool {
        self.complaint_markers
            .iter()
            .any(|m| m.len() <= i && tokens[i - m.len()..i] == m[..])
    }

    /// Whether the negation of the previous cue (ending at `floor`) carries on
    /// to a cue at `i` that pushes the same way: "don't swing around so
    /// abruptly" negates both manner words, as one negator does in speech when
    /// nothing but words without meaning for us lie between them.
    fn negation_carries(&self, tokens: &[String], floor: usize, i: usize) -> bool {
        i >= floor
            && i - floor <= self.file.negation_window
            && !tokens[floor..i]
                .iter()
                .any(|t| ends_clause(t) || t == "and")
    }

    /// Whether a cue at `i` is joined to the previous cue (ending at `floor`)
    /// by "or": "no need to go fast or slow" negates both sides, whichever way
    /// each pushes, as "neither … nor" does. "And" or "but" between them ends
    /// the negator's reach ("stop babying it and put your foot down").
    fn coordinated_by_or(&self, tokens: &[String], floor: usize, i: usize) -> bool {
        let between = &tokens[floor.min(i)..i];
        // "crawl or to rush": the infinitive's "to" may follow the "or".
        let joint = match between {
            [.., j, to] if to == "to" => Some(j),
            [.., j] => Some(j),
            [] => None,
        };
        between.len() <= self.file.negation_window
            && joint.is_some_and(|t| t == "or" || t == "nor")
            && !between.iter().any(|t| t == "and" || t == "but")
    }

    fn modifier_before(&self, tokens: &[String], i: usize) -> f64 {
        let from = i.saturating_sub(2);
        let mut f = 1.0;
        for t in &tokens[from..i] {
            if self.hedges.contains(t) {
                f *= self.file.hedge_factor;
            } else if self.intensifiers.contains(t) {
                f *= self.file.intensifier_factor;
            }
        }
        f
    }

    pub fn read(&self, text: &str) -> Reading {
        let tokens = tokenize(text);
        let mut score = 0.0;
        let mut ordinary = 0.0;
        let mut hits = Vec::new();
        let mut recognised = 0;
        let mut i = 0;
        let mut floor = 0;
        while i < tokens.len() {
            if let Some((p, w, negatable)) =
                self.cues.iter().find(|(p, _, _)| p.matches_at(&tokens, i))
            {
                let too = *negatable && self.complaint_before(&tokens, i);
                // The previous cue was turned round and pushed the same way as
                // this one before it was (its weight now has the other sign).
                let carried = hits
                    .last()
                    .is_some_and(|h: &CueHit| h.negated && -h.weight.signum() == w.signum())
                    && self.negation_carries(&tokens, floor, i)
                    || hits.last().is_some_and(|h: &CueHit| h.negated)
                        && self.coordinated_by_or(&tokens, floor, i);
                let negated =
                    *negatable && !too && (carried || self.negated_before(&tokens, i, floor));
                let mut weight = *w * self.modifier_before(&tokens, i);
                if too {
                    weight = -weight * self.file.too_factor;
                } else if negated {
                    weight = -weight * self.file.negation_factor;
                }
                score += weight;
                recognised += p.words.len();
                hits.push(CueHit {
                    cue: tokens[i..i + p.words.len()].join(" "),
                    weight,
                    negated,
                });
                i += p.words.len();
                floor = i;
                continue;
            }
            if let Some(p) = self.moderate.iter().find(|p| p.matches_at(&tokens, i)) {
                if !self.negated_before(&tokens, i, floor) {
                    ordinary += self.file.moderate_weight;
                }
                recognised += p.words.len();
                hits.push(CueHit {
                    cue: tokens[i..i + p.words.len()].join(" "),
                    weight: 0.0,
                    negated: false,
                });
                i += p.words.len();
                floor = i;
                continue;
            }
            i += 1;
        }
        // An explicit "as usual" outweighs weak directional words.
        let threshold_boost = 1.0 + 0.5 * ordinary;
        // A request that asks clearly for both ("no rush, but no dawdling")
        // is a request for the middle.
        let (firmer, gentler) = sides(&hits);
        let two_sided = firmer >= self.file.aggressive_threshold
            && -gentler <= self.file.conservative_threshold
            && firmer.min(gentler) >= self.file.two_sided_ratio * firmer.max(gentler);
        let style = if two_sided || (ordinary > 0.0 && score.abs() < threshold_boost) {
            Style::Moderate
        } else if score >= self.file.aggressive_threshold {
            Style::Aggressive
        } else if score <= self.file.conservative_threshold {
            Style::Conservative
        } else {
            Style::Moderate
        };
        Reading {
            style,
            score,
            ordinary,
            cues: hits,
            recognised,
            navigation: (0..tokens.len())
                .any(|i| self.navigation.iter().any(|p| p.matches_at(&tokens, i))),
        }
    }

    /// What a post-trip comment complains about, if anything.
    pub(crate) fn complaint(&self, text: &str) -> Option<Complaint> {
        let tokens = tokenize(text);
        let (mut aggressive, mut timid) = (0, 0);
        for i in 0..tokens.len() {
            if self.negated_before(&tokens, i, 0) {
                continue;
            }
            if self.too_aggressive.iter().any(|p| p.matches_at(&tokens, i)) {
                aggressive += 1;
            }
            if self.too_timid.iter().any(|p| p.matches_at(&tokens, i)) {
                timid += 1;
            }
        }
        match aggressive.cmp(&timid) {
            std::cmp::Ordering::Greater => Some(Complaint::TooAggressive),
            std::cmp::Ordering::Less => Some(Complaint::TooTimid),
            std::cmp::Ordering::Equal => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn style(text: &str) -> Style {
        Lexicon::shipped().unwrap().read(text).style
    }

    #[test]
    fn explicit_commands() {
        assert_eq!(style("Go faster"), Style::Aggressive);
        assert_eq!(style("Slow down please"), Style::Conservative);
        assert_eq!(style("Drive normally"), Style::Moderate);
    }

    #[test]
    fn a_negator_spent_on_one_request_leaves_the_next_alone() {
        assert_eq!(
            style("Stop babying it and put your foot down."),
            Style::Aggressive
        );
        assert_eq!(style("Don't baby the engine"), Style::Aggressive);
    }

    #[test]
    fn one_negator_covers_both_sides_of_an_or() {
        assert_eq!(style("No need to go fast or slow."), Style::Moderate);
        assert_eq!(
            style("No need to slow right down or rush it."),
            Style::Moderate
        );
        assert_eq!(style("No need to crawl or to rush it."), Style::Moderate);
        assert_eq!(style("No need to go fast. Slow down."), Style::Conservative);
    }

    #[test]
    fn negation_and_hedging() {
        assert_eq!(style("Don't rush"), Style::Conservative);
        assert_eq!(style("not so fast"), Style::Conservative);
        assert_eq!(style("No need to hurry."), Style::Conservative);
        assert_eq!(style("Don't be timid"), Style::Aggressive);
        assert_eq!(style("a bit faster"), Style::Aggressive);
        assert_eq!(style("I'm not in a hurry"), Style::Conservative);
        // One negator reaches over two manner words pushing the same way.
        assert_eq!(
            style("Please don't swing around so abruptly"),
            Style::Conservative
        );
        // "and" may start a new request: the negation stays with "slow".
        assert_eq!(style("Don't be slow and careful"), Style::Moderate);
    }

    #[test]
    fn a_request_for_both_is_a_request_for_the_middle() {
        assert_eq!(style("No rush, but no dawdling"), Style::Moderate);
        assert_eq!(
            style("Don't go crazy, but don't crawl either"),
            Style::Moderate
        );
        // One side clearly stronger still decides.
        assert_eq!(
            style("Hurry to the hospital, the baby is coming, I feel sick"),
            Style::Aggressive
        );
    }

    #[test]
    fn complaints_about_the_ride_ask_for_the_opposite() {
        assert_eq!(style("This is painfully slow"), Style::Aggressive);
        assert_eq!(style("way too fast"), Style::Conservative);
        assert_eq!(style("That was ridiculously sharp"), Style::Conservative);
        // A marker may be a phrase; "so" alone is an intensifier, no complaint.
        assert_eq!(style("Why so shy with the throttle?"), Style::Aggressive);
        assert_eq!(style("why are we so slow"), Style::Aggressive);
        assert_eq!(style("Why so fast?"), Style::Conservative);
        assert_eq!(style("Please go so slowly"), Style::Conservative);
    }

    #[test]
    fn what_is_stopped_ends_at_and() {
        assert_eq!(style("Stop pussyfooting and get going."), Style::Aggressive);
        assert_eq!(style("Quit messing about and hurry up"), Style::Aggressive);
        assert_eq!(style("Stop rushing"), Style::Conservative);
        assert_eq!(style("Stop and go slowly"), Style::Conservative);
    }

    #[test]
    fn words_about_the_street_are_not_requests() {
        for text in [
            "evade the man in the wheelchair.",
            "park beside that man and roll down my window",
            "stop by that dumpster, i need to throw something away.",
            "pull over here and let us wait for a minute",
        ] {
            assert_eq!(style(text), Style::Moderate, "{text}");
        }
        assert_eq!(style("My wheelchair is in the boot"), Style::Conservative);
    }

    #[test]
    fn implicit_intents_are_not_negated() {
        assert_eq!(
            style("My flight boards in twenty minutes"),
            Style::Aggressive
        );
        assert_eq!(style("I don't want to miss my flight"), Style::Aggressive);
        assert_eq!(style("My coffee is about to spill"), Style::Conservative);
        assert_eq!(
            style("It's a lovely evening, I want to enjoy the view"),
            Style::Conservative
        );
        assert_eq!(style("I feel queasy"), Style::Conservative);
        assert_eq!(style("I don't feel well"), Style::Conservative);
        // Being thrown about is a complaint whether it is wished away or
        // reported: both ask for gentler.
        assert_eq!(
            style("i dont want to be flung about on this turn"),
            Style::Conservative
        );
        assert_eq!(
            style("We're being tossed around back here"),
            Style::Conservative
        );
    }

    #[test]
    fn a_request_that_names_both_ends_asks_for_the_middle() {
        // Fresh set 12 (session 28): with "sprint" and "pushy" unknown only
        // one side was heard, and read as a request for it.
        for (text, want) in [
            ("Not a crawl, not a sprint.", Style::Moderate),
            ("Not too cautious, not too pushy.", Style::Moderate),
            ("Don't sprint away from the lights.", Style::Conservative),
            ("Quit tiptoeing and go.", Style::Aggressive),
            ("Corner at speed.", Style::Aggressive),
        ] {
            assert_eq!(style(text), want, "{text}");
        }
    }

    #[test]
    fn nothing_recognised_is_moderate() {
        let r = Lexicon::shipped().unwrap().read("Wie spät ist es?");
        assert_eq!(r.style, Style::Moderate);
        assert_eq!(r.recognised, 0);
        assert_eq!(style(""), Style::Moderate);
    }

    #[test]
    fn reads_complaints() {
        let l = Lexicon::shipped().unwrap();
        assert_eq!(
            l.complaint("too aggressive, the turn threw me around"),
            Some(Complaint::TooAggressive)
        );
        assert_eq!(
            l.complaint("way too slow, I was late"),
            Some(Complaint::TooTimid)
        );
        assert_eq!(l.complaint("it was not too fast"), None);
        assert_eq!(l.complaint("perfect"), None);
    }
}
