//! Speed reference for the PID: the scenario's target speed, lowered to keep a
//! time headway behind a perceived lead vehicle (a constant-time-gap policy as
//! in openpilot's longitudinal planner) and to stop within the visible range.

use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
pub struct PlannerSettings {
    pub time_headway_s: f64,
    pub standstill_gap_m: f64,
    pub gap_gain: f64,
    pub visibility_decel: f64,
}

/// What the perception stack reports about the vehicle ahead in our lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadObservation {
    /// Bumper-to-bumper distance, m.
    pub gap_m: f64,
    pub speed_mps: f64,
}

#[derive(Debug, Clone)]
pub struct SpeedPlanner {
    settings: PlannerSettings,
}

impl SpeedPlanner {
    pub fn new(settings: PlannerSettings) -> SpeedPlanner {
        SpeedPlanner { settings }
    }

    /// Gap the planner wants behind a lead at ego speed `v`.
    pub fn desired_gap(&self, v: f64) -> f64 {
        self.settings.standstill_gap_m + self.settings.time_headway_s * v.max(0.0)
    }

    /// Reference speed, m/s.
    pub fn reference(
        &self,
        target_mps: f64,
        ego_mps: f64,
        lead: Option<LeadObservation>,
        visibility_m: f64,
    ) -> f64 {
        let s = &self.settings;
        // Stop within what can be seen: v^2 / (2 a) <= visible range.
        let v_visible = (2.0 * s.visibility_decel * visibility_m.max(0.0)).sqrt();
        let mut v = target_mps.min(v_visible);
        if let Some(lead) = lead {
            let follow = lead.speed_mps + s.gap_gain * (lead.gap_m - self.desired_gap(ego_mps));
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

    #[test]
    fn free_road_gives_the_target() {
        assert_eq!(planner().reference(13.89, 5.0, None, 200.0), 13.89);
    }

    #[test]
    fn follows_a_lead_at_the_time_headway() {
        let p = planner();
        let v = 12.5;
        let gap = p.desired_gap(v);
        let r = p.reference(
            13.89,
            v,
            Some(LeadObservation {
                gap_m: gap,
                speed_mps: v,
            }),
            200.0,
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
        );
        assert_eq!(stopped, 0.0);
    }

    #[test]
    fn low_visibility_caps_speed() {
        // sqrt(2 * 3 * 20) = 10.95 m/s
        let r = planner().reference(13.89, 10.0, None, 20.0);
        assert!((r - (120.0f64).sqrt()).abs() < 1e-9);
    }
}
