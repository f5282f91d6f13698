//! drivetune: an in-cabin co-pilot that turns a passenger's words and the road
//! scene into the parameters of the car's motion controllers, after Cui et al.,
//! "On-Board Vision-Language Models for Personalized Autonomous Vehicle Motion
//! Control" (CVPR 2025). See `DESIGN.md` in the shared folder for the map of the
//! paper onto these modules.

pub mod assets;
pub mod can;
pub mod control;
pub mod copilot;
pub mod domain;
pub mod eval;
pub mod llm;
pub mod memory;
pub mod onboard;
pub mod policy;
pub mod scene;
pub mod sim;
pub mod tui;
pub mod vehicle;
