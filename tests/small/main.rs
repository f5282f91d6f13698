//! The quick whole-flow tests in one binary. Each test binary links the
//! whole tree (lance, llama.cpp, whisper.cpp: ~450 MB), about a minute of
//! compile units apiece on 2 cores; these eight take seconds to run, so they
//! share one link. The long and the timing-sensitive tests keep binaries of
//! their own, so they run alone.

#[path = "../common/mod.rs"]
mod common;

mod can_reference;
mod commonroad;
mod copilot;
mod memory_cli;
mod memory_models;
mod policy;
mod scene_photos;
mod tui_screens;
