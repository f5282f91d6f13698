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
pub use dbw_node::{
    NodeCommand, NodeRunOptions, Observer, OverrideKind, SimVehicleNode, run_lockstep,
};
pub use path::{Path, PathPoint, Projection, wrap_angle as wrap};
pub use rng::Rng;
pub use scenario::{LaneChange, LeadSpec, LeadVehicle, Scenario, ScenarioError, Segment};
pub use trip::{TripLog, TripSetup, run_trip};
pub use vehicle::{Actuators, VehicleParams, VehicleSim, VehicleState};
pub use weather::{WeatherEffects, WeatherTable};
pub use world::{
    Perceived, Perception, ROUTE_END_MARGIN_M, Readings, Sample, TripEnd, Truth,
    VISIBILITY_UNREAD_M, World,
};
