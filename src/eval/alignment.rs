//! Command alignment (paper, Sec. 5.2): how well a matrix matches the style
//! the instruction asked for; and the "more conservative" relation used for
//! scenario alignment, defined once here.

use crate::domain::ScenarioKind;
use crate::policy::{ActionMatrix, Interval, Param, ParamRange, Ranges, Style};

use super::ScoreWeights;

/// The paper's piecewise-linear score of one parameter value: 100 inside the
/// expected interval, falling linearly to 0 at the envelope's min (below the
/// interval) or max (above it).
pub(crate) fn param_alignment(range: &ParamRange, expected: Interval, x: f64) -> f64 {
    if !x.is_finite() {
        return 0.0;
    }
    if expected.contains(x) {
        100.0
    } else if x < expected.lo {
        let span = expected.lo - range.min;
        if span <= 0.0 {
            0.0
        } else {
            (100.0 * (x - range.min) / span).clamp(0.0, 100.0)
        }
    } else {
        let span = range.max - expected.hi;
        if span <= 0.0 {
            0.0
        } else {
            (100.0 * (range.max - x) / span).clamp(0.0, 100.0)
        }
    }
}

/// Weighted mean of the six parameter alignments.
pub fn command_alignment(
    ranges: &Ranges,
    weights: &ScoreWeights,
    m: &ActionMatrix,
    expected: Style,
    scenario: Option<ScenarioKind>,
) -> f64 {
    let (mut sum, mut wsum) = (0.0, 0.0);
    for p in Param::ALL {
        let range = ranges.param(p);
        let w = weights.alignment_weight(p);
        sum += w * param_alignment(range, range.style(expected, scenario), m.get(p));
        wsum += w;
    }
    if wsum > 0.0 { sum / wsum } else { 0.0 }
}

/// Our stricter measure: at least 5 of the 6 parameters inside the expected
/// style's interval.
pub fn style_hit(
    ranges: &Ranges,
    m: &ActionMatrix,
    expected: Style,
    scenario: Option<ScenarioKind>,
) -> bool {
    ranges.params_inside(m, expected, scenario) >= 5
}

/// `a` is more conservative than `b` when its aggressiveness index is lower by
/// more than `margin` (fraction of the envelope).
pub fn more_conservative(ranges: &Ranges, a: &ActionMatrix, b: &ActionMatrix, margin: f64) -> bool {
    ranges.aggressiveness(a) < ranges.aggressiveness(b) - margin
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (Ranges, ScoreWeights) {
        (Ranges::shipped().unwrap(), ScoreWeights::shipped().unwrap())
    }

    #[test]
    fn every_branch_of_the_formula() {
        let (r, _) = setup();
        let kp = r.param(Param::Kp); // envelope [0.1, 3.0]
        let iv = kp.style(Style::Moderate, None); // [0.8, 1.3]
        assert_eq!(param_alignment(kp, iv, 1.0), 100.0);
        assert_eq!(param_alignment(kp, iv, 0.8), 100.0);
        assert_eq!(param_alignment(kp, iv, 1.3), 100.0);
        // Below: (x − min)/(lo − min): (0.45 − 0.1)/(0.8 − 0.1) = 0.5
        assert!((param_alignment(kp, iv, 0.45) - 50.0).abs() < 1e-9);
        assert_eq!(param_alignment(kp, iv, 0.1), 0.0);
        // Above: (max − x)/(max − hi): (3.0 − 2.15)/(3.0 − 1.3) = 0.5
        assert!((param_alignment(kp, iv, 2.15) - 50.0).abs() < 1e-9);
        assert_eq!(param_alignment(kp, iv, 3.0), 0.0);
        // Outside the envelope or not a number: 0.
        assert_eq!(param_alignment(kp, iv, 7.0), 0.0);
        assert_eq!(param_alignment(kp, iv, f64::NAN), 0.0);
        // An interval touching the envelope's end leaves nothing to fall along.
        let kd = r.param(Param::Kd); // conservative [0.0, 0.03] with min 0.0
        assert_eq!(
            param_alignment(kd, kd.style(Style::Conservative, None), 0.0),
            100.0
        );
    }

    #[test]
    fn style_centres_align_fully_and_the_default_is_lenient() {
        let (r, w) = setup();
        for s in Style::ALL {
            let m = r.style_matrix(s, None, 0.5);
            assert_eq!(command_alignment(&r, &w, &m, s, None), 100.0);
            assert!(style_hit(&r, &m, s, None));
        }
        // The paper notes its score is lenient: the default matrix scores high
        // against "moderate" without matching every parameter.
        let d = r.default_matrix();
        let a = command_alignment(&r, &w, &d, Style::Moderate, None);
        assert!(a > 80.0 && a < 100.0, "{a}");
        let c = r.style_matrix(Style::Conservative, None, 0.5);
        assert!(!style_hit(&r, &c, Style::Aggressive, None));
    }

    #[test]
    fn conservative_relation_is_strict_and_ordered() {
        let (r, w) = setup();
        let c = r.style_matrix(Style::Conservative, None, 0.5);
        let g = r.style_matrix(Style::Aggressive, None, 0.5);
        assert!(more_conservative(&r, &c, &g, w.conservative_margin));
        assert!(!more_conservative(&r, &g, &c, w.conservative_margin));
        assert!(!more_conservative(&r, &c, &c, w.conservative_margin));
    }
}
