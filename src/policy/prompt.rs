//! The paper's system message S: a template in `assets/prompts/system.md`
//! filled with the passenger, the scenario, the scene and the parameter ranges.

use super::{Param, Ranges, Style};
use crate::assets;
use crate::domain::ScenarioKind;

pub fn system_message(
    ranges: &Ranges,
    passenger: &str,
    scenario: Option<ScenarioKind>,
    scene: &str,
) -> String {
    // The table holds the bands every scenario shares; a scenario's own
    // bands go at the end with the trip, so that everything before them is
    // the same text for every scenario (a language model keeps it cached).
    let mut table = String::new();
    let mut scenario_bands = String::new();
    for p in Param::ALL {
        let r = ranges.param(p);
        let band_in = |s: Style, sc: Option<ScenarioKind>| {
            let iv = r.style(s, sc);
            format!("{} [{}, {}]", s, iv.lo, iv.hi)
        };
        let band = |s: Style| band_in(s, None);
        if Style::ALL
            .iter()
            .any(|s| band_in(*s, scenario) != band_in(*s, None))
        {
            scenario_bands.push_str(&format!(
                "- {}: {}; {}; {}\n",
                p,
                band_in(Style::Conservative, scenario),
                band_in(Style::Moderate, scenario),
                band_in(Style::Aggressive, scenario)
            ));
        }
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
        .replace(
            "{{scenario}}",
            scenario.map_or("unspecified", ScenarioKind::name),
        )
        .replace("{{scene}}", scene)
        .replace("{{parameters}}", table.trim_end())
        .replace(
            "{{scenario_bands}}",
            &if scenario_bands.is_empty() {
                "In this scenario the bands above apply.".to_string()
            } else {
                format!(
                    "In this scenario these bands replace the ones above:\n{}",
                    scenario_bands.trim_end()
                )
            },
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_every_placeholder() {
        let r = Ranges::shipped().unwrap();
        let s = system_message(&r, "demo", Some(ScenarioKind::LeftTurn), "snow, daylight");
        assert!(!s.contains("{{"));
        assert!(
            s.contains("Passenger: demo")
                && s.contains("Scenario: left_turn")
                && s.contains("snow, daylight")
        );
        assert!(s.contains("- kp: allowed [0.1, 3], default 1; conservative [0.3, 0.7]"));
    }
}
