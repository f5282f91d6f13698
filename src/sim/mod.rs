//! The closed-loop simulator: vehicle dynamics of the paper's car, the paper's
//! three scenarios on generated roads, a lead vehicle, and the weathers that
//! change friction, visibility and sensor noise.

mod path;
mod rng;
mod scenario;
mod trip;
mod vehicle;
mod weather;

pub use crate::domain::Weather;
pub use path::{Path, PathPoint, Projection, wrap_angle as wrap};
pub use rng::Rng;
pub use scenario::{LaneChange, LeadSpec, LeadVehicle, Scenario, ScenarioError, Segment};
pub use trip::{Sample, TripEnd, TripLog, TripSetup, run_trip};
pub use vehicle::{Actuators, VehicleParams, VehicleSim, VehicleState};
pub use weather::{WeatherEffects, WeatherTable};
