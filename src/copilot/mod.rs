//! The co-pilot itself: a passenger's `Session` (request → scene → decision →
//! envelope → memory → rating), the camera it looks through, the context it
//! drives with, and the `TripRunner` that drives one trip. The screen, the
//! subcommands and the evaluations all go through here.

mod camera;
mod context;
mod session;
mod trip;

pub use camera::{Camera, FrameSet, Situation};
pub use context::AppContext;
pub use session::{Decision, Passenger, Session, SessionError};
pub use trip::{SimulatedCar, TripError, TripResult, TripRunner, Vehicle};
