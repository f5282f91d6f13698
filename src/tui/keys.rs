//! Keys to actions: a pure function of the state and the key, so the whole
//! key map is unit-tested without a terminal.

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use super::state::{AppState, RatingDialog, TripPhase, View};

#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Action {
    Submit(String),
    ToggleEngage,
    EmergencyStop,
    PushToTalk,
    SaveRating {
        rating: Option<u8>,
        words: Option<String>,
    },
    NextTrip,
    Quit,
    /// What push-to-talk heard: a request, or a rating while the dialog is open.
    Heard(String),
}

/// Longest typed instruction kept (the policy reads at most 2 000 characters).
const MAX_INPUT: usize = 500;

pub(crate) fn handle_key(s: &mut AppState, k: KeyEvent) -> Option<Action> {
    if k.kind == KeyEventKind::Release {
        return None;
    }
    let ctrl = k.modifiers.contains(KeyModifiers::CONTROL);
    // Always available, whatever is on screen.
    match k.code {
        KeyCode::Char('c') | KeyCode::Char('q') if ctrl => return Some(Action::Quit),
        KeyCode::Char('x') if ctrl => return Some(Action::EmergencyStop),
        KeyCode::F(12) => return Some(Action::EmergencyStop),
        // Engaging after a rated trip is the next trip.
        KeyCode::Char('e') if ctrl && s.trip == TripPhase::Done => return Some(Action::NextTrip),
        KeyCode::Char('e') if ctrl => return Some(Action::ToggleEngage),
        _ => {}
    }
    if s.help {
        s.help = false;
        return None;
    }
    if let Some(d) = s.rating.as_mut() {
        if ctrl && k.code == KeyCode::Char('t') {
            return Some(Action::PushToTalk);
        }
        return rating_key(d, k);
    }
    match k.code {
        KeyCode::F(1) => s.help = true,
        KeyCode::Char('?') if s.input.is_empty() => s.help = true,
        KeyCode::F(2) => s.view = View::Passenger,
        KeyCode::F(3) => s.view = View::Monitor,
        KeyCode::F(4) => s.view = View::Memory,
        KeyCode::Tab => s.view = s.view.next(),
        KeyCode::Char('t') if ctrl => return Some(Action::PushToTalk),
        KeyCode::Char('n') if s.input.is_empty() && s.trip == TripPhase::Done => {
            return Some(Action::NextTrip);
        }
        KeyCode::Enter => {
            let text = s.input.trim().to_string();
            s.input.clear();
            if !text.is_empty() {
                return Some(Action::Submit(text));
            }
        }
        KeyCode::Esc => s.input.clear(),
        KeyCode::Backspace => {
            s.input.pop();
        }
        KeyCode::Char(c) if !ctrl && s.input.chars().count() < MAX_INPUT => s.input.push(c),
        _ => {}
    }
    None
}

/// A transcript: with the rating dialog open it rates the trip — saved at
/// once when it names a number of stars ("four stars", "I'd give it a
/// three", "five"), else its words wait in the dialog for the number —
/// otherwise it is a request, as if typed and sent with Enter.
pub(crate) fn heard(s: &mut AppState, text: String) -> Option<Action> {
    let Some(d) = s.rating.as_mut() else {
        return Some(Action::Submit(text));
    };
    let text = text.trim().to_string();
    match spoken_stars(&text) {
        Some(rating) => Some(Action::SaveRating {
            rating: Some(rating),
            words: Some(text).filter(|w| !w.is_empty()),
        }),
        None => {
            d.words = text.chars().take(MAX_INPUT).collect();
            d.words_heard = true;
            s.status = "heard your words; say or press 1-5 for the stars, Enter saves".into();
            None
        }
    }
}

/// The stars a spoken rating names, 1-5. A number word counts where it can
/// only be a rating: the utterance speaks of rating ("give", "rate",
/// "stars", "out of", "score"), or the number ends it ("It was fine, four");
/// "the one turn I hated" names none. Digits always count.
pub fn spoken_stars(text: &str) -> Option<u8> {
    let words: Vec<String> = text
        .split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_lowercase)
        .collect();
    let number = |w: &str| match w {
        "1" | "one" => Some(1),
        "2" | "two" => Some(2),
        "3" | "three" => Some(3),
        "4" | "four" => Some(4),
        "5" | "five" => Some(5),
        _ => None,
    };
    let rating_words = [
        "give", "gave", "rate", "rating", "star", "stars", "score", "out",
    ];
    let speaks_of_rating = words.iter().any(|w| rating_words.contains(&w.as_str()));
    let last = words.len().checked_sub(1);
    words.iter().enumerate().find_map(|(i, w)| {
        let n = number(w)?;
        let digit = w.chars().all(|c| c.is_ascii_digit());
        (digit || speaks_of_rating || Some(i) == last).then_some(n)
    })
}

fn rating_key(d: &mut RatingDialog, k: KeyEvent) -> Option<Action> {
    match k.code {
        KeyCode::Esc => Some(Action::SaveRating {
            rating: None,
            words: None,
        }),
        KeyCode::Enter => Some(Action::SaveRating {
            rating: d.rating,
            words: Some(d.words.trim().to_string()).filter(|w| !w.is_empty()),
        }),
        // Digits rate while no words are typed yet (or the words were
        // spoken and the stars are still missing); after that they are words.
        KeyCode::Char(c @ '1'..='5')
            if d.words.is_empty() || (d.words_heard && d.rating.is_none()) =>
        {
            d.rating = c.to_digit(10).map(|x| x as u8);
            None
        }
        KeyCode::Backspace => {
            if d.words.pop().is_none() {
                d.rating = None;
            }
            None
        }
        KeyCode::Char(c) if d.words.chars().count() < MAX_INPUT => {
            d.words.push(c);
            None
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tui::state::MatrixShown;

    fn state() -> AppState {
        AppState::new(
            "demo",
            "Demo",
            crate::domain::ScenarioKind::LeftTurn,
            MatrixShown {
                matrix: crate::policy::Ranges::shipped().unwrap().default_matrix(),
                style: None,
                params: vec![],
            },
        )
    }

    fn key(c: KeyCode) -> KeyEvent {
        KeyEvent::new(c, KeyModifiers::NONE)
    }

    fn ctrl(c: char) -> KeyEvent {
        KeyEvent::new(KeyCode::Char(c), KeyModifiers::CONTROL)
    }

    #[test]
    fn typing_and_enter_submit_an_instruction() {
        let mut s = state();
        for c in "I'm late".chars() {
            assert_eq!(handle_key(&mut s, key(KeyCode::Char(c))), None);
        }
        assert_eq!(s.input, "I'm late");
        assert_eq!(
            handle_key(&mut s, key(KeyCode::Enter)),
            Some(Action::Submit("I'm late".into()))
        );
        assert!(s.input.is_empty());
        assert_eq!(
            handle_key(&mut s, key(KeyCode::Enter)),
            None,
            "nothing to send"
        );
    }

    #[test]
    fn stop_and_quit_work_from_every_screen() {
        let mut s = state();
        s.help = true;
        assert_eq!(handle_key(&mut s, ctrl('x')), Some(Action::EmergencyStop));
        s.rating = Some(RatingDialog::default());
        assert_eq!(
            handle_key(&mut s, key(KeyCode::F(12))),
            Some(Action::EmergencyStop)
        );
        assert_eq!(handle_key(&mut s, ctrl('c')), Some(Action::Quit));
        assert_eq!(handle_key(&mut s, ctrl('e')), Some(Action::ToggleEngage));
        s.rating = None;
        s.trip = TripPhase::Done;
        assert_eq!(handle_key(&mut s, ctrl('e')), Some(Action::NextTrip));
    }

    #[test]
    fn the_rating_dialog_takes_a_digit_and_words_or_a_skip() {
        let mut s = state();
        s.rating = Some(RatingDialog::default());
        handle_key(&mut s, key(KeyCode::Char('4')));
        for c in "smooth 5 stars".chars() {
            handle_key(&mut s, key(KeyCode::Char(c)));
        }
        assert_eq!(
            handle_key(&mut s, key(KeyCode::Enter)),
            Some(Action::SaveRating {
                rating: Some(4),
                words: Some("smooth 5 stars".into())
            })
        );
        s.rating = Some(RatingDialog::default());
        assert_eq!(
            handle_key(&mut s, key(KeyCode::Esc)),
            Some(Action::SaveRating {
                rating: None,
                words: None
            })
        );
    }

    #[test]
    fn a_spoken_rating_saves_its_stars_or_waits_for_them() {
        let mut s = state();
        // Without the dialog a transcript is a request.
        assert_eq!(
            heard(&mut s, "hurry up".into()),
            Some(Action::Submit("hurry up".into()))
        );
        s.rating = Some(RatingDialog::default());
        assert_eq!(handle_key(&mut s, ctrl('t')), Some(Action::PushToTalk));
        assert_eq!(s.rating.as_ref().map(|d| d.words.as_str()), Some(""));
        let saved = |rating: u8, words: &str| {
            Some(Action::SaveRating {
                rating: Some(rating),
                words: Some(words.into()),
            })
        };
        for (said, stars) in [
            ("Four stars.", 4),
            (" I'd give it a three. ", 3),
            ("Three out of five, the turn was rough.", 3),
            ("It was great, five!", 5),
            ("2", 2),
            ("rating: 1, far too fast", 1),
        ] {
            s.rating = Some(RatingDialog::default());
            assert_eq!(
                heard(&mut s, said.into()),
                saved(stars, said.trim()),
                "{said}"
            );
        }
        // No number it could mean: the words wait in the dialog.
        s.rating = Some(RatingDialog::default());
        assert_eq!(heard(&mut s, "The one turn I hated".into()), None);
        let d = s.rating.clone().expect("still open");
        assert_eq!((d.rating, d.words.as_str()), (None, "The one turn I hated"));
        handle_key(&mut s, key(KeyCode::Char('2')));
        assert_eq!(
            handle_key(&mut s, key(KeyCode::Enter)),
            Some(Action::SaveRating {
                rating: Some(2),
                words: Some("The one turn I hated".into())
            }),
            "after spoken words a digit is the stars"
        );
    }

    #[test]
    fn views_and_help() {
        let mut s = state();
        handle_key(&mut s, key(KeyCode::Tab));
        assert_eq!(s.view, View::Monitor);
        handle_key(&mut s, key(KeyCode::F(4)));
        assert_eq!(s.view, View::Memory);
        handle_key(&mut s, key(KeyCode::Char('?')));
        assert!(s.help);
        handle_key(&mut s, key(KeyCode::Char('z')));
        assert!(!s.help, "any key closes help");
        assert!(s.input.is_empty(), "and is not typed");
    }
}
