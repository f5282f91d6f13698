//! The closed-loop simulator: vehicle dynamics of the paper's car, the paper's
//! three scenarios on generated roads, a lead vehicle, and the weathers that
//! change friction, visibility and sensor noise.

mod dbw_node;
mod manoeuvre;
mod path;
mod rng;
mod scenario;
mod trip;
mod vehicle;
mod weather;
mod world;

pub use crate::domain::Weather;
pub(crate) use dbw_node::Observer;
pub use dbw_node::{NodeCommand, NodeRunOptions, OverrideKind, SimVehicleNode, run_lockstep};
pub use manoeuvre::{Manoeuvre, ManoeuvreRun, ManoeuvreSample, Manoeuvres, run_manoeuvre};
pub use path::{Path, PathPoint, Projection};
pub use rng::Rng;
pub(crate) use scenario::LeadVehicle;
pub use scenario::{LaneChange, LeadSpec, Scenario, ScenarioError, Segment};
pub use trip::{TripLog, TripSetup, run_trip};
pub(crate) use vehicle::{Actuators, VehicleSim};
pub use vehicle::{VehicleParams, VehicleState};
pub use weather::{WeatherEffects, WeatherTable};
pub(crate) use world::{Perceived, Perception, ROUTE_END_MARGIN_M};
pub use world::{Readings, Sample, TripEnd};
