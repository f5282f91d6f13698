//! The co-pilot itself: a passenger's `Session` (request → scene → decision →
//! envelope → memory → rating) and the camera it looks through. The screen,
//! `ask`, the demo and the evaluations all decide through a `Session`.

mod camera;
mod session;

pub use camera::{Camera, FrameSet, Situation};
pub use session::{Decision, Passenger, Session, SessionError};
