//! The closed-loop simulator: vehicle dynamics of the paper's car, the paper's
//! three scenarios on generated roads, a lead vehicle, and the weathers that
//! change friction, visibility and sensor noise.

mod dbw_node;
mod path;
mod rng;
mod scenario;
mod trip;
mod vehicle;
mod weather;
mod world;

pub use crate::domain::Weather;
pub(crate) use dbw_node::Observer;
pub use dbw_node::OverrideKind;
pub use dbw_node::{NodeCommand, NodeRunOptions, SimVehicleNode, run_lockstep};
pub use path::Path;
pub use path::PathPoint;
pub use path::Projection;
pub use rng::Rng;
pub use scenario::LeadSpec;
pub(crate) use scenario::LeadVehicle;
pub use scenario::ScenarioError;
pub use scenario::{LaneChange, Scenario, Segment};
pub use trip::{TripLog, TripSetup, run_trip};
pub use vehicle::VehicleParams;
pub use vehicle::VehicleState;
pub(crate) use vehicle::{Actuators, VehicleSim};
pub use weather::WeatherEffects;
pub use weather::WeatherTable;
pub use world::Readings;
pub use world::Sample;
pub use world::TripEnd;
pub(crate) use world::{Perceived, Perception, ROUTE_END_MARGIN_M};
