//! The paper's scenarios, read from `assets/scenarios/*.toml`: road geometry,
//! lane changes, speeds and the lead vehicle.

use serde::Deserialize;
use thiserror::Error;

use super::path::Path;
use crate::assets::{self, AssetError};
use crate::domain::{ScenarioKind, UnknownScenario};

#[derive(Debug, Error)]
pub enum ScenarioError {
    #[error(transparent)]
    Asset(#[from] AssetError),
    #[error(transparent)]
    Unknown(#[from] UnknownScenario),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Segment {
    Straight {
        length_m: f64,
    },
    /// A curve of this radius turning this angle; with `transition_m`, it
    /// is reached and left through clothoids of that length (the curvature
    /// grows linearly, as road design does it), which count in the angle.
    Arc {
        radius_m: f64,
        angle_deg: f64,
        #[serde(default)]
        transition_m: f64,
    },
}

#[derive(Debug, Clone, Deserialize)]
pub struct LaneChange {
    pub start_s_m: f64,
    pub length_m: f64,
    pub to_lane: u32,
}

#[derive(Debug, Clone, Deserialize)]
pub struct LeadSpec {
    pub initial_gap_m: f64,
    pub initial_speed_kmh: f64,
    pub acceleration_mps2: f64,
    pub target_speed_kmh: f64,
    pub lane: u32,
}

#[derive(Debug, Clone, Deserialize)]
struct ScenarioFile {
    name: ScenarioKind,
    description: String,
    initial_speed_kmh: f64,
    target_speed_kmh: f64,
    max_time_s: f64,
    lane_width_m: f64,
    lanes: u32,
    segment: Vec<Segment>,
    #[serde(default)]
    lane_change: Vec<LaneChange>,
    lead: Option<LeadSpec>,
}

/// A scenario with its roads built: the lane-0 centreline (the road frame) and
/// the ego's reference path (which moves across lanes where the scenario says).
#[derive(Debug, Clone)]
pub struct Scenario {
    pub kind: ScenarioKind,
    pub description: String,
    pub initial_speed_mps: f64,
    pub target_speed_mps: f64,
    pub max_time_s: f64,
    pub lane_width_m: f64,
    pub lanes: u32,
    pub lane_changes: Vec<LaneChange>,
    pub lead: Option<LeadSpec>,
    /// Centreline of lane 0.
    pub road: Path,
    /// The ego's reference path.
    pub reference: Path,
}

const KMH: f64 = 1.0 / 3.6;
/// Sampling of the generated paths, m (our choice: fine enough that the
/// curvature of the 23.89 m curve is exact to 0.1 %).
const PATH_DS: f64 = 0.2;

impl Scenario {
    /// All shipped scenarios, in the paper's order.
    pub fn all() -> Result<Vec<Scenario>, ScenarioError> {
        assets::SCENARIOS
            .iter()
            .map(|a| Scenario::parse(*a))
            .collect()
    }

    /// The shipped scenario of this kind.
    pub fn of(kind: ScenarioKind) -> Result<Scenario, ScenarioError> {
        let s = Scenario::parse(assets::SCENARIOS[kind.index()])?;
        if s.kind != kind {
            return Err(ScenarioError::Asset(AssetError::Invalid {
                path: assets::SCENARIOS[kind.index()].0.into(),
                message: format!("names scenario {}, expected {kind}", s.kind),
            }));
        }
        Ok(s)
    }

    /// The shipped scenario of this name (`acceleration`, `lane_change`, `left_turn`).
    pub fn by_name(name: &str) -> Result<Scenario, ScenarioError> {
        Scenario::of(name.parse()?)
    }

    /// Its name as the assets, the memory and the reports spell it.
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    pub fn parse(asset: (&str, &str)) -> Result<Scenario, ScenarioError> {
        let f: ScenarioFile = assets::parse_toml(asset)?;
        let bad = |m: String| {
            ScenarioError::Asset(AssetError::Invalid {
                path: asset.0.into(),
                message: m,
            })
        };
        if f.segment.is_empty() {
            return Err(bad("at least one [[segment]] is required".into()));
        }
        for seg in &f.segment {
            let ok = match seg {
                Segment::Straight { length_m } => *length_m > 0.0,
                Segment::Arc {
                    radius_m,
                    angle_deg,
                    transition_m,
                } => {
                    // The two clothoids turn transition / radius between them.
                    *radius_m > 1.0
                        && angle_deg.abs() <= 360.0
                        && *transition_m >= 0.0
                        && *transition_m / radius_m <= angle_deg.to_radians().abs()
                }
            };
            if !ok {
                return Err(bad(format!("invalid segment {seg:?}")));
            }
        }
        for lc in &f.lane_change {
            if lc.to_lane >= f.lanes || lc.length_m <= 0.0 {
                return Err(bad(format!(
                    "lane change to lane {} of {} lanes",
                    lc.to_lane, f.lanes
                )));
            }
        }
        let road_xy = centreline(&f.segment);
        let road = Path::from_points(&road_xy);
        let offsets = |s: f64| lane_offset(s, &f.lane_change, f.lane_width_m);
        // Offset every road point sideways by the ego's lane offset at that arc length.
        let reference_xy: Vec<(f64, f64)> = road
            .points()
            .iter()
            .map(|p| {
                let o = offsets(p.s);
                (p.x - o * p.psi.sin(), p.y + o * p.psi.cos())
            })
            .collect();
        Ok(Scenario {
            kind: f.name,
            description: f.description,
            initial_speed_mps: f.initial_speed_kmh * KMH,
            target_speed_mps: f.target_speed_kmh * KMH,
            max_time_s: f.max_time_s,
            lane_width_m: f.lane_width_m,
            lanes: f.lanes,
            lane_changes: f.lane_change,
            lead: f.lead,
            road,
            reference: Path::from_points(&reference_xy),
        })
    }

    /// Lateral offset of the ego's reference from lane 0 at road arc length s.
    pub(crate) fn reference_offset(&self, s: f64) -> f64 {
        lane_offset(s, &self.lane_changes, self.lane_width_m)
    }

    /// Where the car starts: rear axle at the beginning of the route, on the
    /// reference path, at the scenario's initial speed.
    pub(crate) fn initial_state(&self, vehicle: &super::VehicleParams) -> super::VehicleState {
        let start = self.reference.at(vehicle.cg_to_rear_m());
        super::VehicleState {
            x: start.x,
            y: start.y,
            psi: start.psi,
            vx: self.initial_speed_mps,
            ..Default::default()
        }
    }

    /// Lateral limits of the paved road relative to the lane-0 centre.
    pub fn road_edges(&self) -> (f64, f64) {
        (
            -0.5 * self.lane_width_m,
            (self.lanes as f64 - 0.5) * self.lane_width_m,
        )
    }
}

fn centreline(segments: &[Segment]) -> Vec<(f64, f64)> {
    let (mut x, mut y, mut psi) = (0.0f64, 0.0f64, 0.0f64);
    let mut pts = vec![(x, y)];
    for seg in segments {
        match *seg {
            Segment::Straight { length_m } => {
                let n = (length_m / PATH_DS).ceil() as usize;
                let d = length_m / n as f64;
                for _ in 0..n {
                    x += d * psi.cos();
                    y += d * psi.sin();
                    pts.push((x, y));
                }
            }
            Segment::Arc {
                radius_m,
                angle_deg,
                transition_m,
            } => {
                let angle = angle_deg.to_radians();
                let kappa = angle.signum() / radius_m;
                // The circular part is shorter by the clothoids' share of the angle.
                let circular = radius_m * angle.abs() - transition_m;
                let length = circular + 2.0 * transition_m;
                let n = (length / PATH_DS).ceil() as usize;
                let d = length / n as f64;
                let curvature = |s: f64| {
                    let ramp = if transition_m > 0.0 {
                        (s / transition_m).min((length - s) / transition_m).min(1.0)
                    } else {
                        1.0
                    };
                    kappa * ramp
                };
                for i in 0..n {
                    // Each step an arc of its middle's curvature: its chord.
                    let dpsi = curvature((i as f64 + 0.5) * d) * d;
                    let chord = if dpsi.abs() > 1e-12 {
                        d * (dpsi / 2.0).sin() / (dpsi / 2.0)
                    } else {
                        d
                    };
                    let mid = psi + dpsi / 2.0;
                    x += chord * mid.cos();
                    y += chord * mid.sin();
                    psi += dpsi;
                    pts.push((x, y));
                }
            }
        }
    }
    pts
}

/// The lane change's lateral profile over its length, 0 → 1: a sine of
/// lateral acceleration (a cycloid). Zero slope and curvature at both ends,
/// so no steering step, and at a constant speed the smallest peak lateral
/// jerk of the usual profiles: 4π² D/T³ (D the offset, T the duration)
/// against the quintic's 60 D/T³, which minimises the *integral* of the
/// squared jerk. A 3.6 m lane change over 50 m at 50 km/h asks 3.05 m/s³
/// where the quintic asked 4.63 (the shipped one is 70 m: 1.1 m/s³).
fn lane_change_profile(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    let tau = 2.0 * std::f64::consts::PI;
    t - (tau * t).sin() / tau
}

fn lane_offset(s: f64, changes: &[LaneChange], width: f64) -> f64 {
    let mut lane = 0.0;
    for lc in changes {
        let target = lc.to_lane as f64;
        let t = (s - lc.start_s_m) / lc.length_m;
        if t <= 0.0 {
            break;
        }
        lane += (target - lane) * lane_change_profile(t);
    }
    lane * width
}

/// The lead vehicle: drives along lane `lane` of the road, accelerating at a
/// constant rate to its target speed.
#[derive(Debug, Clone)]
pub(crate) struct LeadVehicle {
    pub spec: LeadSpec,
    /// Arc length of its centre along the road.
    pub s: f64,
    pub speed: f64,
}

impl LeadVehicle {
    pub fn new(spec: &LeadSpec, ego_s: f64, vehicle_length: f64) -> LeadVehicle {
        LeadVehicle {
            spec: spec.clone(),
            s: ego_s + spec.initial_gap_m + vehicle_length,
            speed: spec.initial_speed_kmh * KMH,
        }
    }

    pub fn step(&mut self, dt: f64) {
        let target = self.spec.target_speed_kmh * KMH;
        let a = if self.speed < target {
            self.spec.acceleration_mps2
        } else {
            0.0
        };
        let v_next = (self.speed + a * dt).min(target.max(self.speed));
        self.s += 0.5 * (self.speed + v_next) * dt;
        self.speed = v_next;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_scenarios_have_the_paper_geometry() {
        let all = Scenario::all().unwrap();
        assert_eq!(all.len(), 3);
        let acc = &all[0];
        assert_eq!(acc.initial_speed_mps, 0.0);
        assert!((acc.target_speed_mps - 50.0 / 3.6).abs() < 1e-9);
        let lead = acc.lead.as_ref().unwrap();
        assert_eq!(
            (
                lead.initial_gap_m,
                lead.acceleration_mps2,
                lead.target_speed_kmh
            ),
            (30.0, 1.26, 45.0)
        );
        let turn = &all[2];
        let mid = turn
            .reference
            .at(30.0 + 23.89 * std::f64::consts::FRAC_PI_4);
        assert!((mid.kappa - 1.0 / 23.89).abs() < 1e-3, "{}", mid.kappa);
        let end = turn.reference.points().last().unwrap();
        assert!((end.psi - std::f64::consts::FRAC_PI_2).abs() < 1e-3);
        let lc = &all[1];
        assert!((3.5..=3.7).contains(&lc.lane_width_m));
        assert!((lc.reference_offset(150.0) - lc.lane_width_m).abs() < 1e-9);
        assert_eq!(lc.reference_offset(300.0), 0.0);
        assert_eq!(lc.reference_offset(10.0), 0.0);
    }

    /// The lateral jerk a path asks of a car that follows it exactly at a
    /// constant speed v: v³ dκ/ds, the curvature's slope taken over 4 m
    /// (the sampled path's curvature is a numerical derivative).
    fn peak_path_jerk(path: &Path, v: f64) -> f64 {
        let p = path.points();
        let k = 10; // 2 m at PATH_DS
        (k..p.len() - k)
            .map(|i| {
                v.powi(3) * (p[i + k].kappa - p[i - k].kappa).abs() / (p[i + k].s - p[i - k].s)
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn the_paths_ask_less_lateral_jerk_than_the_safety_layer_allows() {
        let cap = crate::vehicle::SafetyLimits::shipped()
            .unwrap()
            .lateral_jerk_max
            .unwrap();
        let turn = Scenario::by_name("left_turn").unwrap();
        let lc = Scenario::by_name("lane_change").unwrap();
        let (j_turn, j_lc) = (
            peak_path_jerk(&turn.reference, turn.target_speed_mps),
            peak_path_jerk(&lc.reference, lc.target_speed_mps),
        );
        // v³ / (R L) = 2.42 for the turn's 10 m clothoids; 4π² D v³ / L³ =
        // 1.11 for the 70 m lane change.
        assert!((j_turn - 2.42).abs() < 0.1, "{j_turn}");
        assert!((j_lc - 1.11).abs() < 0.1, "{j_lc}");
        assert!(j_turn < 0.7 * cap && j_lc < 0.7 * cap);
        // Without the clothoids the curvature steps at the arc's ends: an
        // unbounded jerk, which the 4 m slope reads as 6 m/s³.
        let text = crate::assets::SCENARIOS[ScenarioKind::LeftTurn.index()]
            .1
            .replace("transition_m = 10.0", "transition_m = 0.0");
        let stepped = Scenario::parse(("left_turn.toml", &text)).unwrap();
        assert!(peak_path_jerk(&stepped.reference, turn.target_speed_mps) > 1.5 * cap);
        // The clothoid's curvature grows linearly from the arc's start.
        let quarter = turn.reference.at(32.5).kappa;
        assert!((quarter - 0.25 / 23.89).abs() < 2e-3, "{quarter}");
    }

    #[test]
    fn an_arc_whose_clothoids_turn_more_than_its_angle_is_refused() {
        let text = crate::assets::SCENARIOS[ScenarioKind::LeftTurn.index()]
            .1
            .replace("transition_m = 10.0", "transition_m = 40.0");
        let e = Scenario::parse(("left_turn.toml", &text))
            .unwrap_err()
            .to_string();
        assert!(e.contains("invalid segment"), "{e}");
    }

    #[test]
    fn lead_accelerates_to_its_target() {
        let spec = Scenario::by_name("acceleration").unwrap().lead.unwrap();
        let mut lead = LeadVehicle::new(&spec, 0.0, 4.89);
        for _ in 0..1000 {
            lead.step(0.02);
        }
        assert!((lead.speed - 12.5).abs() < 1e-9);
        // 9.92 s at 1.26 m/s^2 (62 m), then 10.08 s at 12.5 m/s (126 m)
        let expected = 30.0 + 4.89 + 12.5f64.powi(2) / (2.0 * 1.26) + 12.5 * (20.0 - 12.5 / 1.26);
        assert!((lead.s - expected).abs() < 0.05, "{} vs {expected}", lead.s);
    }

    #[test]
    fn unknown_scenario_is_a_clear_error() {
        let e = Scenario::by_name("roundabout").unwrap_err().to_string();
        assert!(e.contains("roundabout") && e.contains("left_turn"));
    }
}
