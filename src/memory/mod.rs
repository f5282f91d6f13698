//! The paper's memory module: one memory per passenger on LanceDB, searched
//! by instruction similarity, whose retrieved entries become the policy's
//! history H; profiles say who the passenger is and where their trips start.

mod claim;
mod embed;
mod location;
mod minilm;
mod profile;
mod queue;
mod store;

use std::path::PathBuf;

use thiserror::Error;

pub use embed::{EmbedError, Embedder, HashEmbedder, cosine, words};
pub use location::{MemoryConfigFile, MemoryLocation, S3Config};
pub use minilm::{MiniLmEmbedder, sha256_hex};
pub(crate) use profile::validate_name;
pub use profile::{Preset, Presets, Profile};
pub use store::{
    Compacted, MemoryEntry, MemoryStore, Outcome, Retrieved, StoreSettings, Stored, Synced,
    VECTOR_INDEX,
};

/// The car's local queue of writes for an object store, under the data directory.
pub const QUEUE_DIR: &str = "memory-queue";

/// What the passenger and the safety driver are told while writes wait in
/// the car's queue for the fleet's store.
pub fn queued_note(waiting: usize) -> String {
    format!(
        "the memory store is out of reach: {waiting} write(s) wait in this car's queue (the next write or `drivetune memory sync` uploads them)"
    )
}

#[derive(Debug, Error)]
pub enum MemoryError {
    #[error("passenger name '{name}' is not allowed: {why}")]
    BadName { name: String, why: String },
    #[error("no profile for passenger '{name}' (looked for {path}; shipped profiles: {shipped})")]
    NoProfile {
        name: String,
        path: PathBuf,
        shipped: String,
    },
    #[error("profile of '{name}': {why}")]
    BadProfile { name: String, why: String },
    #[error("memory location '{uri}' is not usable: {why}")]
    BadLocation { uri: String, why: String },
    #[error("memory config {path}: {why}")]
    BadConfig { path: PathBuf, why: String },
    #[error(
        "the memory store at {uri} cannot be reached: {why} (writes wait in the car's local queue; `drivetune memory sync` uploads them)"
    )]
    Unreachable { uri: String, why: String },
    #[error("the local write queue in {dir}: {why}")]
    Queue { dir: PathBuf, why: String },
    #[error("cannot open the memory at {uri}: {why}")]
    Open { uri: String, why: String },
    #[error(
        "the memory of '{user}' at {uri} is damaged: {why} (the rest of the database is untouched; restore the passenger's export with `drivetune memory import`, or `drivetune memory forget --user {user} --all`)"
    )]
    Corrupt {
        user: String,
        uri: String,
        why: String,
    },
    #[error("the table for '{user}' is not a drivetune memory: {why}")]
    Foreign { user: String, why: String },
    #[error(
        "the memory of '{user}' has schema version {found}; this drivetune reads up to {supported} (upgrade drivetune)"
    )]
    NewerSchema {
        user: String,
        found: u32,
        supported: u32,
    },
    #[error(
        "the memory of '{user}' was embedded with '{stored}', the embedder in use is '{current}' (re-embed it with `drivetune memory reembed --user {user}`, or use the same embedder)"
    )]
    EmbedderMismatch {
        user: String,
        stored: String,
        current: String,
    },
    #[error("memory database error for '{user}': {why}")]
    Database { user: String, why: String },
    #[error("'{0}' is not a memory entry id")]
    BadId(String),
    #[error("'{0}' is not a scenario name")]
    BadFilter(String),
    #[error("rating {0} is outside 1-5")]
    BadRating(u8),
    #[error("passenger '{user}' has no entry {id}")]
    NoEntry { user: String, id: String },
    #[error(transparent)]
    Embed(#[from] EmbedError),
}
