//! Speed reference for the PID: the scenario's target speed, lowered to keep a
//! time headway behind a perceived lead vehicle (a constant-time-gap policy as
//! in openpilot's longitudinal planner) and to stop within the visible range.

use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
pub struct PlannerSettings {
    pub time_headway_s: f64,
    /// The headway a gentle matrix keeps (openpilot's "relaxed"), s: reached
    /// at `relaxed_at_kp` and below, blended in from `relaxed_below_kp`.
    pub relaxed_time_headway_s: f64,
    pub relaxed_below_kp: f64,
    pub relaxed_at_kp: f64,
    pub standstill_gap_m: f64,
    pub gap_gain: f64,
    pub visibility_decel: f64,
    /// Share of the road's grip (friction x g) the planner lets a curve use as
    /// lateral acceleration.
    pub lateral_grip_fraction: f64,
    /// Deceleration the planner allows itself to reach a curve's speed, m/s^2.
    pub curve_decel: f64,
    /// How long before a curve its speed should already be reached, s (the
    /// speed loop follows a falling reference with a lag).
    pub curve_lead_time_s: f64,
    /// Friction assumed when nothing estimates it (the live loop).
    pub friction_when_unknown: f64,
    /// How far ahead the lead's tracked acceleration is played forward before
    /// its speed enters the gap rule, s.
    pub lead_accel_lookahead_s: f64,
    /// How far ahead the plan is checked for sharing a lead's lane, m.
    pub lead_meet_horizon_m: f64,
    /// A lead closer than this time to collision is followed whatever the plan, s.
    pub lead_close_ttc_s: f64,
}

impl PlannerSettings {
    /// A lead we close in on fast enough that it counts whatever the plan
    /// (the same rule in simulation and on the car).
    pub(crate) fn lead_is_close(&self, gap_m: f64, closing_mps: f64) -> bool {
        closing_mps > 0.1 && gap_m / closing_mps < self.lead_close_ttc_s
    }
}

const GRAVITY_MPS2: f64 = 9.81;

/// What the perception stack reports about the vehicle ahead in our lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadObservation {
    /// Bumper-to-bumper distance, m.
    pub gap_m: f64,
    pub speed_mps: f64,
}

#[derive(Debug, Clone)]
pub(crate) struct SpeedPlanner {
    settings: PlannerSettings,
}

impl SpeedPlanner {
    pub fn new(settings: PlannerSettings) -> SpeedPlanner {
        SpeedPlanner { settings }
    }

    /// Time headway for a matrix with this Kp: the standard one from
    /// `relaxed_below_kp` up, the relaxed one at `relaxed_at_kp` and below,
    /// linear between (a gentle launch falls back from the lead; a gentle
    /// passenger wants the larger gap anyway, so the car need not close it).
    pub(crate) fn time_headway(&self, kp: f64) -> f64 {
        let s = &self.settings;
        s.time_headway_s + self.relaxed(kp) * (s.relaxed_time_headway_s - s.time_headway_s)
    }

    /// How relaxed a matrix with this Kp drives: 0 from `relaxed_below_kp`
    /// up, 1 at `relaxed_at_kp` and below.
    fn relaxed(&self, kp: f64) -> f64 {
        let s = &self.settings;
        let r =
            ((s.relaxed_below_kp - kp) / (s.relaxed_below_kp - s.relaxed_at_kp)).clamp(0.0, 1.0);
        if r.is_finite() { r } else { 0.0 }
    }

    /// Gap the planner wants behind a lead at ego speed `v` with this headway.
    pub(crate) fn desired_gap(&self, v: f64, headway_s: f64) -> f64 {
        self.settings.standstill_gap_m + headway_s * v.max(0.0)
    }

    /// Highest speed now from which every curve in the preview can be taken
    /// within the road's grip: at a point `d` m ahead with curvature `kappa`
    /// the car may go sqrt(grip / |kappa|), and it must be able to slow to
    /// that at `curve_decel` over `d`, less the `curve_lead_time_s` it travels
    /// at `ego_mps` while the speed loop catches up. Autoware's velocity
    /// smoother caps lateral acceleration too; ours scales the cap with the
    /// friction, so a curve that is easy on a dry road is taken slower on snow.
    pub(crate) fn curve_speed_limit(
        &self,
        preview: impl Iterator<Item = (f64, f64)>,
        ego_mps: f64,
        friction: Option<f64>,
    ) -> f64 {
        let s = &self.settings;
        let mu = friction
            .filter(|f| f.is_finite() && *f > 0.0)
            .unwrap_or(s.friction_when_unknown);
        let grip = s.lateral_grip_fraction * mu * GRAVITY_MPS2;
        let lead_m = s.curve_lead_time_s * ego_mps.max(0.0);
        preview
            .filter(|(d, k)| d.is_finite() && k.is_finite() && k.abs() > 1e-6)
            .map(|(d, k)| (grip / k.abs() + 2.0 * s.curve_decel * (d - lead_m).max(0.0)).sqrt())
            .fold(f64::INFINITY, f64::min)
    }

    /// The lead as it will be `lead_accel_lookahead_s` from now: its speed
    /// moved by its tracked acceleration, so the gap rule answers a lead that
    /// speeds up or brakes before the gap has changed (openpilot's planner
    /// also predicts the lead with its acceleration).
    pub(crate) fn anticipate(
        &self,
        lead: LeadObservation,
        lead_accel_mps2: f64,
    ) -> LeadObservation {
        let ahead = lead.speed_mps + self.settings.lead_accel_lookahead_s * lead_accel_mps2;
        LeadObservation {
            speed_mps: if ahead.is_finite() {
                ahead.max(0.0)
            } else {
                lead.speed_mps
            },
            ..lead
        }
    }

    /// Reference speed, m/s, keeping `headway_s` behind the lead.
    pub fn reference(
        &self,
        target_mps: f64,
        ego_mps: f64,
        lead: Option<LeadObservation>,
        visibility_m: f64,
        headway_s: f64,
    ) -> f64 {
        let s = &self.settings;
        // Stop within what can be seen: v^2 / (2 a) <= visible range.
        let v_visible = (2.0 * s.visibility_decel * visibility_m.max(0.0)).sqrt();
        let mut v = target_mps.min(v_visible);
        if let Some(lead) = lead {
            let follow =
                lead.speed_mps + s.gap_gain * (lead.gap_m - self.desired_gap(ego_mps, headway_s));
            v = v.min(follow.max(0.0));
        }
        v.max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ControllerConfig;

    fn planner() -> SpeedPlanner {
        SpeedPlanner::new(ControllerConfig::shipped().unwrap().planner)
    }

    /// The shipped standard time headway, so the tests follow the asset.
    fn headway() -> f64 {
        ControllerConfig::shipped().unwrap().planner.time_headway_s
    }

    #[test]
    fn the_lead_is_anticipated_by_its_acceleration() {
        let p = planner();
        let look = ControllerConfig::shipped()
            .unwrap()
            .planner
            .lead_accel_lookahead_s;
        let lead = LeadObservation {
            gap_m: 20.0,
            speed_mps: 5.0,
        };
        let a = p.anticipate(lead, 1.5);
        assert_eq!(a.gap_m, 20.0);
        assert!((a.speed_mps - (5.0 + 1.5 * look)).abs() < 1e-12);
        // A braking lead lowers the reference before the gap closes; never below 0.
        assert!(p.anticipate(lead, -2.0).speed_mps < 5.0);
        assert_eq!(p.anticipate(lead, -100.0).speed_mps, 0.0);
        assert_eq!(p.anticipate(lead, f64::NAN).speed_mps, 5.0);
        let slow = p.reference(20.0, 8.0, Some(p.anticipate(lead, -2.0)), 200.0, headway());
        assert!(slow < p.reference(20.0, 8.0, Some(lead), 200.0, headway()));
    }

    #[test]
    fn a_gentle_matrix_keeps_the_relaxed_headway() {
        let p = planner();
        let s = ControllerConfig::shipped().unwrap().planner;
        assert_eq!(p.time_headway(1.0), s.time_headway_s);
        assert_eq!(p.time_headway(s.relaxed_below_kp), s.time_headway_s);
        assert_eq!(p.time_headway(s.relaxed_at_kp), s.relaxed_time_headway_s);
        assert_eq!(p.time_headway(0.3), s.relaxed_time_headway_s);
        let half = 0.5 * (s.relaxed_below_kp + s.relaxed_at_kp);
        let mid = 0.5 * (s.time_headway_s + s.relaxed_time_headway_s);
        assert!((p.time_headway(half) - mid).abs() < 1e-12);
        // At the same gap and speeds the relaxed headway asks a lower speed.
        let lead = LeadObservation {
            gap_m: 30.0,
            speed_mps: 10.0,
        };
        let standard = p.reference(20.0, 10.0, Some(lead), 200.0, p.time_headway(1.0));
        let relaxed = p.reference(20.0, 10.0, Some(lead), 200.0, p.time_headway(0.5));
        let expected = s.gap_gain * 10.0 * (s.relaxed_time_headway_s - s.time_headway_s);
        assert!(
            (standard - relaxed - expected).abs() < 1e-9,
            "{standard} {relaxed}"
        );
    }

    #[test]
    fn free_road_gives_the_target() {
        assert_eq!(
            planner().reference(13.89, 5.0, None, 200.0, headway()),
            13.89
        );
    }

    #[test]
    fn follows_a_lead_at_the_time_headway() {
        let p = planner();
        let v = 12.5;
        let gap = p.desired_gap(v, headway());
        let r = p.reference(
            13.89,
            v,
            Some(LeadObservation {
                gap_m: gap,
                speed_mps: v,
            }),
            200.0,
            headway(),
        );
        assert!((r - v).abs() < 1e-12);
        let closer = p.reference(
            13.89,
            v,
            Some(LeadObservation {
                gap_m: gap - 10.0,
                speed_mps: v,
            }),
            200.0,
            headway(),
        );
        assert!((closer - (v - 3.0)).abs() < 1e-9);
        let stopped = p.reference(
            13.89,
            0.0,
            Some(LeadObservation {
                gap_m: 2.0,
                speed_mps: 0.0,
            }),
            200.0,
            headway(),
        );
        assert_eq!(stopped, 0.0);
    }

    /// The paper's curve (R = 23.89 m) at 30 km/h needs 2.9 m/s^2: within the
    /// grip of a dry or wet road, not of snow, where the planner slows to
    /// sqrt(0.7 * 0.35 * 9.81 * 23.89) = 7.57 m/s at the curve and brakes for
    /// it at the curve deceleration ahead of it.
    #[test]
    fn curves_are_capped_by_the_road_grip_and_approached_braking_gently() {
        let p = planner();
        let s = ControllerConfig::shipped().unwrap().planner;
        let kappa = 1.0 / 23.89;
        let at_curve = |mu: f64| p.curve_speed_limit([(0.0, kappa)].into_iter(), 8.33, Some(mu));
        assert!(at_curve(0.9) > 8.33 && at_curve(0.6) > 8.33);
        let snow = at_curve(0.35);
        let expected = (s.lateral_grip_fraction * 0.35 * 9.81 / kappa).sqrt();
        assert!((snow - expected).abs() < 1e-9 && snow < 8.33, "{snow}");
        // 30 m before the curve: what braking at curve_decel allows over the 30 m
        // less the distance covered in the lead time.
        let v = 8.33;
        let before = p.curve_speed_limit([(0.0, 0.0), (30.0, kappa)].into_iter(), v, Some(0.35));
        let room = 30.0 - s.curve_lead_time_s * v;
        assert!(room > 0.0);
        assert!((before - (expected.powi(2) + 2.0 * s.curve_decel * room).sqrt()).abs() < 1e-9);
        // Within the lead distance the curve's own speed already applies.
        let near = p.curve_speed_limit(
            [(0.5 * s.curve_lead_time_s * v, kappa)].into_iter(),
            v,
            Some(0.35),
        );
        assert!((near - expected).abs() < 1e-9);
        // A straight road, or nothing known about the road, limits nothing / assumes the
        // configured friction.
        assert_eq!(
            p.curve_speed_limit([(0.0, 0.0)].into_iter(), 8.33, Some(0.35)),
            f64::INFINITY
        );
        let unknown = p.curve_speed_limit([(0.0, kappa)].into_iter(), 8.33, None);
        assert_eq!(unknown, at_curve(s.friction_when_unknown));
        assert_eq!(
            p.curve_speed_limit([(0.0, kappa)].into_iter(), 8.33, Some(f64::NAN)),
            unknown
        );
    }

    #[test]
    fn low_visibility_caps_speed() {
        // sqrt(2 * 3 * 20) = 10.95 m/s
        let r = planner().reference(13.89, 10.0, None, 20.0, headway());
        assert!((r - (120.0f64).sqrt()).abs() < 1e-9);
    }
}
