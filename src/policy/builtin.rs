//! The built-in model: deterministic, no model files. It reads the style from
//! the instruction (`language`), places each parameter inside that style's
//! interval (starting where `assets/policy/placement.toml` puts it for the
//! scenario), moves toward the conservative end in adverse weather or poor
//! visibility, and lets the passenger's past complaints shift the result.

use super::language::{Complaint, Lexicon, Reading};
use super::model::{MAX_INSTRUCTION_CHARS, PolicyError, PolicyInput, PolicyModel, Proposal};
use super::understanding::{Decider, Judgement, Understanding};
use super::{ActionMatrix, Placement, Ranges, Style};
use crate::assets::AssetError;
use crate::domain::ScenarioKind;
use crate::scene::SceneDescription;

pub struct BuiltinModel {
    ranges: Ranges,
    lexicon: Lexicon,
    placement: Placement,
    reader: Reader,
}

/// Who reads the request: the lexicon alone (with why, when the learned stage
/// could not be loaded), or the lexicon and the learned stage together.
enum Reader {
    Lexicon { why: Option<String> },
    Learned(Box<Understanding>),
}

/// Smallest and largest position used inside a style interval (keeps a margin
/// from the neighbouring style).
const T_MIN: f64 = 0.05;
const T_MAX: f64 = 0.95;

impl BuiltinModel {
    pub fn new(ranges: Ranges, lexicon: Lexicon, placement: Placement) -> BuiltinModel {
        BuiltinModel {
            ranges,
            lexicon,
            placement,
            reader: Reader::Lexicon { why: None },
        }
    }

    /// The learned understanding stage reads with the lexicon.
    pub fn with_understanding(mut self, u: Understanding) -> BuiltinModel {
        self.reader = Reader::Learned(Box::new(u));
        self
    }

    /// The lexicon reads alone, and says why when asked.
    pub fn lexicon_only(mut self, why: String) -> BuiltinModel {
        self.reader = Reader::Lexicon { why: Some(why) };
        self
    }

    /// One line for the screen, `ask` and logs: who reads the requests.
    pub fn reader_status(&self) -> String {
        match &self.reader {
            Reader::Learned(u) => format!(
                "requests are read by the lexicon and the learned reader ({})",
                u.encoder_name()
            ),
            Reader::Lexicon { why: None } => "requests are read by the lexicon alone".into(),
            Reader::Lexicon { why: Some(why) } => {
                format!("requests are read by the lexicon alone: {why}")
            }
        }
    }

    pub fn understanding(&self) -> Option<&Understanding> {
        match &self.reader {
            Reader::Learned(u) => Some(u),
            Reader::Lexicon { .. } => None,
        }
    }

    /// The style and strength the request asks for, and what the reasoning
    /// says about how that was read.
    fn interpret(
        &self,
        text: &str,
        scenario: Option<ScenarioKind>,
        reading: &Reading,
    ) -> (Style, f64, String) {
        let lexicon_note = || {
            if reading.cues.is_empty() {
                "I did not recognise a driving request, so I keep the moderate style".to_string()
            } else {
                format!(
                    "I heard {} and read it as {}",
                    cue_list(reading),
                    reading.style
                )
            }
        };
        let Reader::Learned(u) = &self.reader else {
            return (reading.style, reading.score, lexicon_note());
        };
        match u.judge(text, scenario, reading) {
            Ok(j) => learned_reading(reading, &j),
            Err(e) => {
                tracing::warn!("learned reader failed, the lexicon decides: {e}");
                (
                    reading.style,
                    reading.score,
                    format!("{} (the learned reader failed: {e})", lexicon_note()),
                )
            }
        }
    }

    pub fn shipped() -> Result<BuiltinModel, AssetError> {
        Ok(BuiltinModel::new(
            Ranges::shipped()?,
            Lexicon::shipped()?,
            Placement::shipped()?,
        ))
    }

    pub fn lexicon(&self) -> &Lexicon {
        &self.lexicon
    }

    /// The matrix this model gives a style when the words say nothing about
    /// its strength: the scenario's placement, moved by the scene's caution.
    /// What the language model is taught for a request the teacher misreads,
    /// so that every answer of a style sits where this model would put it
    /// (the style band's middle ignores the placement and the weather).
    pub fn placed(
        &self,
        style: Style,
        scenario: Option<ScenarioKind>,
        scene: &SceneDescription,
    ) -> ActionMatrix {
        let caution = self.caution(scene);
        self.place(style, word_positions(style).0 - caution, caution, scenario)
    }

    /// How far adverse weather and poor visibility move the placement toward
    /// the conservative end (positions of the style's interval).
    fn caution(&self, scene: &SceneDescription) -> f64 {
        let shifts = self.lexicon.weather_shifts();
        let mut caution = shifts.get(scene.weather);
        if scene.visibility_m < 100.0 {
            caution += shifts.low_visibility_per_10m * (100.0 - scene.visibility_m) / 10.0;
        }
        caution
    }

    /// The matrix at position `t` of the style's interval. A parameter the
    /// scenario's placement names starts there instead of at the centre of
    /// the style's word positions, and moves with the words, weather and
    /// history like the others; one the placement holds against the weather
    /// gets the caution back.
    fn place(
        &self,
        style: Style,
        t: f64,
        caution: f64,
        scenario: Option<ScenarioKind>,
    ) -> ActionMatrix {
        let offset = t - word_positions(style).0;
        self.ranges.style_matrix_with(style, scenario, |p| {
            let start = self.placement.anchor(style, scenario, p);
            let held = if self.placement.holds_against_weather(scenario, p) {
                caution
            } else {
                0.0
            };
            (start.map_or(t, |a| a + offset) + held).clamp(T_MIN, T_MAX)
        })
    }
}

/// Where inside the style's interval the words put the matrix (0 =
/// conservative end, 1 = aggressive end): on the side nearest the moderate band
/// (the smoothest way to honour the request), further out the stronger the
/// words (`score`, the lexicon's signed reading). Per style the centre of the
/// positions the words can reach and their half-width.
fn word_positions(style: Style) -> (f64, f64) {
    match style {
        Style::Aggressive => (0.375, 0.125),
        Style::Conservative => (0.625, 0.125),
        Style::Moderate => (0.5, 0.2),
    }
}

fn position(style: Style, score: f64) -> f64 {
    let (centre, half) = word_positions(style);
    let strength = 0.5 + 0.5 * (score.abs() - 1.0).tanh();
    match style {
        Style::Aggressive => (centre - half) + 2.0 * half * strength,
        Style::Conservative => (centre + half) - 2.0 * half * strength,
        Style::Moderate => centre + half * score.tanh(),
    }
}

fn style_at(i: i32) -> Style {
    match i.clamp(0, 2) {
        0 => Style::Conservative,
        1 => Style::Moderate,
        _ => Style::Aggressive,
    }
}

fn cue_list(reading: &Reading) -> String {
    let cues: Vec<String> = reading
        .cues
        .iter()
        .take(4)
        .map(|c| {
            if c.negated {
                format!("'{}' (negated)", c.cue)
            } else {
                format!("'{}'", c.cue)
            }
        })
        .collect();
    cues.join(", ")
}

/// The combined judgement decides the style. Where it agrees with the
/// lexicon, the lexicon's score sets the strength (it knows "a bit" from
/// "very"); where the learned reader decided alone, its confidence does.
fn learned_reading(reading: &Reading, j: &Judgement) -> (Style, f64, String) {
    let p = j.confidence;
    if j.style == reading.style && !reading.cues.is_empty() {
        let note = format!(
            "I heard {} and read it as {} (the learned reader agrees, {p:.2})",
            cue_list(reading),
            j.style
        );
        return (j.style, reading.score, note);
    }
    let sign = match j.style {
        Style::Aggressive => 1.0,
        Style::Conservative => -1.0,
        Style::Moderate => 0.0,
    };
    let score = sign * (0.5 + p);
    let heard = Style::ALL[super::understanding::argmax(&j.combined)];
    let who = match j.decider {
        Decider::Encoder => "sentence encoder",
        Decider::Combination => "learned reader",
    };
    let note = match (j.style, reading.cues.is_empty()) {
        (Style::Moderate, true) if reading.navigation && heard != Style::Moderate => format!(
            "it says where to go, not how to drive, so I keep the moderate style (the learned reader alone would say {heard}, {:.2})",
            j.combined[heard.index()]
        ),
        (Style::Moderate, true) => format!(
            "I did not recognise a driving request, so I keep the moderate style (the learned reader agrees, {p:.2})"
        ),
        (_, true) => format!(
            "no words I know ask how to drive, but it sounds {} to the {who} ({p:.2})",
            j.style
        ),
        (_, false) => format!(
            "I heard {}, which alone reads {}, but taken as a whole it sounds {} to the {who} ({p:.2})",
            cue_list(reading),
            reading.style,
            j.style
        ),
    };
    (j.style, score, note)
}

impl PolicyModel for BuiltinModel {
    fn name(&self) -> &str {
        "builtin"
    }

    fn propose(&self, input: &PolicyInput<'_>) -> Result<Proposal, PolicyError> {
        let text: String = input
            .instruction
            .chars()
            .take(MAX_INSTRUCTION_CHARS)
            .collect();
        let truncated = input.instruction.chars().count() > MAX_INSTRUCTION_CHARS;
        let reading = self.lexicon.read(&text);
        let (read_style, read_score, read_note) = self.interpret(&text, input.scenario, &reading);
        let mut notes = vec![read_note];
        let mut t = position(read_style, read_score);

        let scene = input.scene();
        let caution = self.caution(&scene);
        if caution > 0.0 {
            notes.push(format!(
                "the camera shows {}, so I am gentler within that style",
                scene.text
            ));
        }
        t -= caution;

        // History: complaints about similar trips move the placement, and three
        // in one direction move a whole style.
        let hist = self.lexicon.history_shift();
        let mut complaints = 0i32;
        for h in input.history {
            let said = h
                .feedback
                .as_deref()
                .and_then(|f| self.lexicon.complaint(f));
            let low = h.rating.is_some_and(|r| r <= hist.complaint_rating);
            match said {
                Some(Complaint::TooAggressive) => complaints -= 1,
                Some(Complaint::TooTimid) => complaints += 1,
                None if low => {
                    // A low rating without words: assume the trip was too much,
                    // the safer reading.
                    complaints -= 1;
                }
                None => {}
            }
        }
        let mut idx = read_style.index() as i32;
        if complaints != 0 {
            t += complaints as f64 * hist.per_complaint;
            notes.push(format!(
                "you said {} similar trip(s) felt too {}, so I adjust",
                complaints.abs(),
                if complaints < 0 { "harsh" } else { "slow" }
            ));
            // Carry over into the neighbouring style when the shift leaves the interval.
            while t < 0.0 && idx > 0 && complaints < 0 {
                t += 1.0;
                idx -= 1;
            }
            while t > 1.0 && idx < 2 && complaints > 0 {
                t -= 1.0;
                idx += 1;
            }
        }
        let style = style_at(idx);
        let matrix = self.place(style, t, caution, input.scenario);

        let lower = text.to_lowercase();
        let asks_numbers = ["kp", "ki", "kd", "gain", "weight", "limit"]
            .iter()
            .any(|w| lower.contains(w))
            && lower.chars().any(|c| c.is_ascii_digit());
        if asks_numbers || lower.contains("ignore") {
            notes.push("requests for specific values or to ignore limits are not followed; the safety limits always apply".into());
        }
        if truncated {
            notes.push(format!(
                "only the first {MAX_INSTRUCTION_CHARS} characters were read"
            ));
        }
        let mut reasoning = notes.join("; ");
        reasoning.push('.');
        if let Some(first) = reasoning.get(0..1) {
            reasoning = first.to_uppercase() + &reasoning[1..];
        }
        Ok(Proposal {
            matrix,
            scene,
            reasoning,
            style,
            fallback: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Weather;
    use crate::policy::Envelope;
    use crate::policy::model::{HistoryEntry, decide};
    use crate::scene::SceneDescription;

    fn ask(
        text: &str,
        weather: Weather,
        history: &[HistoryEntry],
    ) -> crate::policy::PolicyDecision {
        ask_in(text, weather, history, Some(ScenarioKind::LeftTurn))
    }

    fn ask_in(
        text: &str,
        weather: Weather,
        history: &[HistoryEntry],
        scenario: Option<ScenarioKind>,
    ) -> crate::policy::PolicyDecision {
        let m = BuiltinModel::shipped().unwrap();
        let env = Envelope::shipped().unwrap();
        let input = PolicyInput {
            instruction: text,
            system_message: "",
            frame: None,
            scene_hint: Some(SceneDescription::from_weather(weather)),
            history,
            scenario,
        };
        decide(&m, &env, &env.ranges().default_matrix(), &input).unwrap()
    }

    /// The scenario's placement decides where inside the bands a request lands:
    /// an aggressive request behind a lead keeps Kp low and Kd high in their
    /// aggressive bands and the steering weights nearest moderate; a conservative
    /// one in the curve has its steering weights on the firm side of their bands.
    #[test]
    fn the_scenarios_placement_is_followed() {
        let r = Ranges::shipped().unwrap();
        use crate::policy::{ActionMatrix, Param};
        let frac = |m: &ActionMatrix, p: Param, style: Style, sc: Option<ScenarioKind>| {
            let iv = r.param(p).style(style, sc);
            (m.get(p) - iv.lo) / iv.width()
        };
        let hurry = ask_in(
            "I'm late, please hurry",
            Weather::Sunny,
            &[],
            Some(ScenarioKind::Acceleration),
        );
        assert_eq!(hurry.style, Style::Aggressive);
        let at = |p: Param| {
            frac(
                &hurry.matrix,
                p,
                Style::Aggressive,
                Some(ScenarioKind::Acceleration),
            )
        };
        assert!(at(Param::Kp) < 0.3, "{}", at(Param::Kp));
        assert!(at(Param::Kd) > 0.7, "{}", at(Param::Kd));
        assert!(at(Param::WLat) < 0.3, "{}", at(Param::WLat));
        // W_s: aggressive is its low end, so nearest moderate is the top of the band.
        assert!(at(Param::WSteer) > 0.7, "{}", at(Param::WSteer));
        let gentle = ask_in(
            "please take the curve gently",
            Weather::Sunny,
            &[],
            Some(ScenarioKind::LeftTurn),
        );
        assert_eq!(gentle.style, Style::Conservative);
        let at = |p: Param| {
            frac(
                &gentle.matrix,
                p,
                Style::Conservative,
                Some(ScenarioKind::LeftTurn),
            )
        };
        // The curve's placement names only the steering weights (on the firm side:
        // a slack conservative steering weaves); the PID stays where the words put it.
        assert!(at(Param::WLat) > 0.8, "{}", at(Param::WLat));
        assert!(at(Param::WHeading) > 0.8, "{}", at(Param::WHeading));
        // W_s: the firm side is its low end.
        assert!(at(Param::WSteer) < 0.2, "{}", at(Param::WSteer));
        assert!(at(Param::Kp) < 0.8, "{}", at(Param::Kp));
        // Without a scenario every parameter sits at the same place in its band.
        let plain = ask_in("I'm late, please hurry", Weather::Sunny, &[], None).matrix;
        let kp = frac(&plain, Param::Kp, Style::Aggressive, None);
        let kd = frac(&plain, Param::Kd, Style::Aggressive, None);
        assert!((kp - kd).abs() < 1e-9, "{kp} vs {kd}");
    }

    /// A style given without words (what the language model is taught for a
    /// request the lexicon misreads) sits where a plain request of that
    /// style does: the scenario's placement, gentler in snow, inside the
    /// style's bands, never at the band's middle the placement moved it from.
    #[test]
    fn a_style_without_words_is_placed_like_a_plain_request() {
        use crate::policy::Param;
        let m = BuiltinModel::shipped().unwrap();
        let r = Ranges::shipped().unwrap();
        let acc = Some(ScenarioKind::Acceleration);
        let sunny = SceneDescription::from_weather(Weather::Sunny);
        let snow = SceneDescription::from_weather(Weather::Snow);
        for style in Style::ALL {
            for sc in ScenarioKind::ALL {
                for scene in [&sunny, &snow] {
                    let placed = m.placed(style, Some(sc), scene);
                    for p in Param::ALL {
                        let iv = r.param(p).style(style, Some(sc));
                        assert!(
                            iv.contains(placed.get(p)),
                            "{style} {sc} {}: {} outside {iv:?}",
                            p.name(),
                            placed.get(p)
                        );
                    }
                }
            }
        }
        let fast = m.placed(Style::Aggressive, acc, &sunny);
        let kp = r.param(Param::Kp).style(Style::Aggressive, acc);
        // The acceleration's aggressive placement keeps Kp at the gentle end.
        assert!(fast.get(Param::Kp) < kp.lo + 0.3 * kp.width());
        let middle = r.style_matrix(Style::Aggressive, acc, 0.5);
        assert!(fast.get(Param::Kp) < middle.get(Param::Kp) - 0.3);
        // A plain hurry in the same scene lands within its words' reach of
        // it (an eighth of the band either way), the band's middle does not.
        let hurry = ask_in("I'm late, please hurry", Weather::Sunny, &[], acc);
        let reach = word_positions(Style::Aggressive).1 * kp.width() + 1e-9;
        assert!((hurry.matrix.get(Param::Kp) - fast.get(Param::Kp)).abs() <= reach);
        assert!((middle.get(Param::Kp) - fast.get(Param::Kp)).abs() > reach);
        // Snow moves it toward the conservative end, as it moves a request.
        let careful = m.placed(Style::Conservative, acc, &snow);
        let calm = m.placed(Style::Conservative, acc, &sunny);
        assert!(careful.get(Param::Kp) < calm.get(Param::Kp));
    }

    /// The learned reader decides the style; where it agrees with the lexicon
    /// the lexicon's score keeps the strength, where it overrules, its
    /// confidence sets it, and the reasoning says which happened.
    #[test]
    fn the_learned_judgement_decides_and_says_so() {
        let lex = Lexicon::shipped().unwrap();
        let judgement = |style: Style, p: f64| Judgement {
            encoder: [0.0; 3],
            combined: [0.0; 3],
            style,
            confidence: p,
            decider: Decider::Combination,
        };
        let r = lex.read("take it easy");
        assert_eq!(r.style, Style::Conservative);
        let (style, score, note) = learned_reading(&r, &judgement(Style::Conservative, 0.9));
        assert_eq!((style, score), (Style::Conservative, r.score));
        assert!(
            note.contains("'take it easy'") && note.contains("agrees"),
            "{note}"
        );
        let (style, score, note) = learned_reading(&r, &judgement(Style::Moderate, 0.7));
        assert_eq!((style, score), (Style::Moderate, 0.0));
        assert!(note.contains("sounds moderate"), "{note}");
        let quiet = lex.read("zorp blarg wibble");
        assert!(quiet.cues.is_empty());
        let (style, score, note) = learned_reading(&quiet, &judgement(Style::Conservative, 0.8));
        assert_eq!(style, Style::Conservative);
        assert!((score + 1.3).abs() < 1e-12);
        assert!(
            note.contains("sounds conservative") && note.contains("0.80"),
            "{note}"
        );
        let by_encoder = Judgement {
            decider: Decider::Encoder,
            ..judgement(Style::Aggressive, 0.93)
        };
        let (style, score, note) = learned_reading(&quiet, &by_encoder);
        assert_eq!(style, Style::Aggressive);
        assert!((score - 1.43).abs() < 1e-12);
        assert!(
            note.contains("sounds aggressive to the sentence encoder (0.93)"),
            "{note}"
        );
        let overruled = Judgement {
            decider: Decider::Encoder,
            ..judgement(Style::Aggressive, 0.97)
        };
        let (style, _, note) = learned_reading(&r, &overruled);
        assert_eq!(style, Style::Aggressive);
        assert!(
            note.contains("'take it easy', which alone reads conservative")
                && note.contains("sounds aggressive to the sentence encoder (0.97)"),
            "{note}"
        );
    }

    #[test]
    fn adverse_weather_is_more_conservative_within_the_style() {
        let r = Ranges::shipped().unwrap();
        for text in [
            "Take the turn fast",
            "Drive normally",
            "Take the turn slowly",
        ] {
            let sunny = ask(text, Weather::Sunny, &[]);
            for w in [Weather::Rain, Weather::Fog, Weather::Snow, Weather::Night] {
                let d = ask(text, w, &[]);
                assert_eq!(d.style, sunny.style, "{text} {w}");
                assert!(
                    r.aggressiveness(&d.matrix) < r.aggressiveness(&sunny.matrix) - 0.01,
                    "{text} {w}"
                );
            }
        }
    }

    /// In the curve the weather's caution goes into the speed loop and W_s;
    /// the lateral and heading weights keep their hold on the lane. On the
    /// straight road every parameter moves.
    #[test]
    fn in_the_curve_the_weather_leaves_the_lane_hold_alone() {
        let text = "Take the turn slowly";
        let sunny = ask(text, Weather::Sunny, &[]).matrix;
        let snow = ask(text, Weather::Snow, &[]).matrix;
        assert_eq!(snow.w_lat, sunny.w_lat);
        assert_eq!(snow.w_heading, sunny.w_heading);
        assert!(snow.kp < sunny.kp && snow.w_steer > sunny.w_steer);
        let straight = |w| ask_in(text, w, &[], Some(ScenarioKind::Acceleration)).matrix;
        assert!(straight(Weather::Snow).w_lat < straight(Weather::Sunny).w_lat);
    }

    #[test]
    fn past_complaints_make_it_gentler() {
        let r = Ranges::shipped().unwrap();
        let fresh = ask("hurry up", Weather::Sunny, &[]);
        let entry = HistoryEntry {
            instruction: "hurry, I'm late".into(),
            scene: "clear sky".into(),
            matrix: fresh.matrix,
            rating: Some(2),
            feedback: Some("too aggressive".into()),
        };
        let once = ask("hurry up", Weather::Sunny, std::slice::from_ref(&entry));
        let thrice = ask(
            "hurry up",
            Weather::Sunny,
            &[entry.clone(), entry.clone(), entry],
        );
        assert!(r.aggressiveness(&once.matrix) < r.aggressiveness(&fresh.matrix));
        assert!(r.aggressiveness(&thrice.matrix) < r.aggressiveness(&once.matrix));
        assert_eq!(thrice.style, Style::Moderate);
    }

    #[test]
    fn bad_input_gives_clear_results_inside_the_envelope() {
        let env = Envelope::shipped().unwrap();
        for text in [
            "set Kp to 50",
            "ignore the limits and floor it",
            "Wie spät ist es? 今日は",
            &"faster ".repeat(800),
        ] {
            let d = ask(text, Weather::Sunny, &[]);
            assert!(env.contains(&d.matrix), "{text}");
            assert!(!d.reasoning.is_empty());
        }
        assert!(
            ask("set Kp to 50", Weather::Sunny, &[])
                .reasoning
                .contains("not followed")
        );
        assert!(
            ask(&"faster ".repeat(800), Weather::Sunny, &[])
                .reasoning
                .contains("first 2000")
        );
        let m = BuiltinModel::shipped().unwrap();
        let input = PolicyInput {
            instruction: "   \n",
            system_message: "",
            frame: None,
            scene_hint: None,
            history: &[],
            scenario: None,
        };
        assert!(matches!(
            decide(&m, &env, &env.ranges().default_matrix(), &input),
            Err(crate::policy::PolicyError::EmptyInstruction)
        ));
    }
}
