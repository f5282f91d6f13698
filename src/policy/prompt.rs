//! The paper's system message S: a template in `assets/prompts/system.md`
//! filled with the passenger, the scenario, the scene and the parameter ranges.

use super::{Param, Ranges, Style};
use crate::assets;

pub fn system_message(
    ranges: &Ranges,
    passenger: &str,
    scenario: Option<&str>,
    scene: &str,
) -> String {
    let mut table = String::new();
    for p in Param::ALL {
        let r = ranges.param(p);
        let band = |s: Style| {
            let iv = r.style(s, scenario);
            format!("{} [{}, {}]", s, iv.lo, iv.hi)
        };
        table.push_str(&format!(
            "- {}: allowed [{}, {}], default {}; {}; {}; {}\n",
            p,
            r.min,
            r.max,
            r.default,
            band(Style::Conservative),
            band(Style::Moderate),
            band(Style::Aggressive)
        ));
    }
    assets::SYSTEM_PROMPT
        .1
        .replace("{{passenger}}", passenger)
        .replace("{{scenario}}", scenario.unwrap_or("unspecified"))
        .replace("{{scene}}", scene)
        .replace("{{parameters}}", table.trim_end())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_every_placeholder() {
        let r = Ranges::shipped().unwrap();
        let s = system_message(&r, "demo", Some("left_turn"), "snow, daylight");
        assert!(!s.contains("{{"));
        assert!(
            s.contains("Passenger: demo")
                && s.contains("Scenario: left_turn")
                && s.contains("snow, daylight")
        );
        assert!(s.contains("- kp: allowed [0.1, 3], default 1; conservative [0.3, 0.7]"));
    }
}
