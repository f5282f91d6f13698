//! The safety envelope: the one place that decides whether a matrix may reach
//! the controllers. Whatever a model, a passenger or a file proposes, the
//! matrix that leaves `Envelope::apply` is finite, inside every parameter's
//! [min, max] and no further than `max_step` from the matrix in force.

use serde::Serialize;

use super::{ActionMatrix, Param, Ranges};
use crate::assets::AssetError;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClampReason {
    /// NaN or infinity: rejected, the value in force is kept.
    NonFinite,
    BelowMin,
    AboveMax,
    /// The update would have moved the parameter further than `max_step`.
    StepLimit,
}

/// One intervention of the envelope, kept in the decision record and shown on
/// the safety driver's screen.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Clamp {
    pub param: Param,
    pub proposed: f64,
    pub applied: f64,
    pub reason: ClampReason,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvelopeOutcome {
    pub matrix: ActionMatrix,
    pub clamps: Vec<Clamp>,
}

#[derive(Debug, Clone)]
pub struct Envelope {
    ranges: Ranges,
}

impl Envelope {
    pub fn new(ranges: Ranges) -> Envelope {
        Envelope { ranges }
    }

    pub fn shipped() -> Result<Envelope, AssetError> {
        Ok(Envelope::new(Ranges::shipped()?))
    }

    pub fn ranges(&self) -> &Ranges {
        &self.ranges
    }

    /// True when every parameter is finite and inside [min, max].
    pub fn contains(&self, m: &ActionMatrix) -> bool {
        Param::ALL.iter().all(|&p| {
            let v = m.get(p);
            v.is_finite() && self.ranges.param(p).global().contains(v)
        })
    }

    /// Checks `proposed` against the envelope, starting from the matrix in force.
    pub fn apply(&self, current: &ActionMatrix, proposed: &ActionMatrix) -> EnvelopeOutcome {
        let mut matrix = *current;
        let mut clamps = Vec::new();
        for p in Param::ALL {
            let range = self.ranges.param(p);
            // The matrix in force is normally inside already; make sure, so that a
            // corrupted "current" cannot widen the step window.
            let cur = current.get(p);
            let cur = if cur.is_finite() {
                cur.clamp(range.min, range.max)
            } else {
                range.default
            };
            let want = proposed.get(p);
            let mut record = |applied: f64, reason| {
                clamps.push(Clamp {
                    param: p,
                    proposed: want,
                    applied,
                    reason,
                })
            };
            let value = if !want.is_finite() {
                record(cur, ClampReason::NonFinite);
                cur
            } else {
                let mut v = want;
                if v < range.min {
                    v = range.min;
                    record(v, ClampReason::BelowMin);
                } else if v > range.max {
                    v = range.max;
                    record(v, ClampReason::AboveMax);
                }
                let (lo, hi) = (cur - range.max_step, cur + range.max_step);
                if v < lo || v > hi {
                    v = v.clamp(lo, hi);
                    record(v, ClampReason::StepLimit);
                }
                v
            };
            matrix.set(p, value);
        }
        EnvelopeOutcome { matrix, clamps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn envelope() -> Envelope {
        Envelope::shipped().unwrap()
    }

    #[test]
    fn inside_values_pass_unchanged() {
        let e = envelope();
        let d = e.ranges().default_matrix();
        let out = e.apply(&d, &d);
        assert_eq!(out.matrix, d);
        assert!(out.clamps.is_empty());
    }

    #[test]
    fn nan_and_infinity_keep_the_value_in_force() {
        let e = envelope();
        let d = e.ranges().default_matrix();
        let mut bad = d;
        bad.kp = f64::NAN;
        bad.w_steer = f64::INFINITY;
        bad.ki = f64::NEG_INFINITY;
        let out = e.apply(&d, &bad);
        assert_eq!(out.matrix, d);
        assert_eq!(out.clamps.len(), 3);
        assert!(
            out.clamps
                .iter()
                .all(|c| c.reason == ClampReason::NonFinite)
        );
    }

    #[test]
    fn out_of_range_is_clamped_and_step_limited() {
        let e = envelope();
        let d = e.ranges().default_matrix();
        let mut wild = d;
        wild.kp = 50.0; // "set Kp to 50"
        let out = e.apply(&d, &wild);
        // 50 -> max 3.0 -> one step of 1.5 from 1.0 = 2.5
        assert_eq!(out.matrix.kp, 2.5);
        let reasons: Vec<_> = out.clamps.iter().map(|c| c.reason).collect();
        assert_eq!(reasons, vec![ClampReason::AboveMax, ClampReason::StepLimit]);
        // A second update may go the rest of the way to the envelope's edge, not beyond.
        let out2 = e.apply(&out.matrix, &wild);
        assert_eq!(out2.matrix.kp, 3.0);
        let mut low = d;
        low.w_lat = -4.0;
        let out3 = e.apply(&d, &low);
        assert_eq!(out3.matrix.w_lat, 0.05);
        assert_eq!(out3.clamps[0].reason, ClampReason::BelowMin);
    }

    #[test]
    fn corrupted_current_matrix_cannot_widen_the_window() {
        let e = envelope();
        let mut cur = e.ranges().default_matrix();
        cur.kp = 1e9;
        cur.ki = f64::NAN;
        let out = e.apply(&cur, &cur);
        assert!(e.contains(&out.matrix));
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -100.0f64..100.0,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(f64::MAX),
            1 => Just(-f64::MAX),
            1 => Just(1e308),
        ]
    }

    fn any_matrix() -> impl Strategy<Value = ActionMatrix> {
        proptest::array::uniform6(any_f64()).prop_map(|v| ActionMatrix::from_fn(|p| v[p as usize]))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn never_lets_a_value_out(current in any_matrix(), proposed in any_matrix()) {
            let e = envelope();
            let out = e.apply(&current, &proposed);
            prop_assert!(e.contains(&out.matrix));
            // A chain of updates stays inside too, and each step respects max_step.
            let next = e.apply(&out.matrix, &proposed);
            prop_assert!(e.contains(&next.matrix));
            for p in Param::ALL {
                let step = e.ranges().param(p).max_step;
                prop_assert!((next.matrix.get(p) - out.matrix.get(p)).abs() <= step + 1e-12);
            }
            // Every parameter that changed value from what was proposed is reported.
            for p in Param::ALL {
                if out.matrix.get(p) != proposed.get(p) {
                    prop_assert!(out.clamps.iter().any(|c| c.param == p));
                }
            }
        }
    }
}
