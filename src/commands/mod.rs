//! Subcommands of the binary that have grown their own file.

pub mod memory;
pub mod speech;
pub mod study;
pub mod understanding;
