//! The co-pilot itself: a passenger's `Session` (request → scene → decision →
//! envelope → memory → rating), the camera it looks through, the context it
//! drives with, and the `TripRunner` that drives one trip. The screen, the
//! subcommands and the evaluations all go through here.

mod camera;
mod context;
mod session;
mod trip;

pub use camera::{Camera, Situation};

pub use camera::FrameSet;
pub use context::AppContext;
pub use session::SessionError;
pub use session::{Decision, Passenger, Session};
pub use trip::TripError;
pub use trip::{SimulatedCar, TripResult, TripRunner, Vehicle};
