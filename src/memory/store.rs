//! The per-passenger memory on LanceDB: one table per passenger, one row per
//! decision (and the trip that followed it), searched by instruction
//! similarity. H <- [I, D, P, F] in the paper's notation.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use arrow_array::types::Float32Type;
use arrow_array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, RecordBatchIterator, StringArray, UInt64Array,
};
use arrow_schema::{ArrowError, DataType, Field, Schema, SchemaRef};
use futures::TryStreamExt;
use lancedb::DistanceType;
use lancedb::query::{ExecutableQuery, QueryBase, Select};
use serde::{Deserialize, Serialize};

use super::claim::{Claim, Claims};
use super::embed::Embedder;
use super::location::MemoryLocation;
use super::queue::{QueuedWrite, WriteQueue};
use super::{MemoryError, validate_name};
use crate::assets::{self, AssetError};
use crate::policy::{ActionMatrix, HistoryEntry};

/// Bumped whenever the row layout changes; older tables are migrated or refused.
pub(crate) const SCHEMA_VERSION: u32 = 1;
const META_VERSION: &str = "drivetune.memory.schema_version";
const META_EMBEDDER: &str = "drivetune.memory.embedder";
const META_PASSENGER: &str = "drivetune.memory.passenger";
/// When a passenger's table gets its vector index and how fresh another
/// process's writes are: `assets/memory/store.toml`, where the reasons are.
#[derive(Debug, Clone, Deserialize)]
pub struct StoreSettings {
    /// From this many rows a table carries an IVF-flat index.
    pub index_threshold_rows: usize,
    /// Rows that may wait outside the index before they are folded in.
    pub index_refresh_rows: usize,
    /// Rows per IVF partition.
    pub index_partition_rows: usize,
    /// LanceDB's read consistency interval, seconds.
    pub consistency_interval_s: f64,
    /// Object store: retries of one request, and the time they may take, seconds.
    pub store_max_retries: usize,
    pub store_retry_timeout_s: u64,
    /// Tries of a commit that lost a race with another car's commit.
    pub commit_retries: usize,
    /// Compact a table each time its version reaches a multiple of this (0: never).
    pub compact_every_versions: u64,
    /// Versions younger than this survive a compaction's clean-up, seconds.
    pub keep_versions_s: u64,
    /// After the store failed a write, writes go straight to the local queue
    /// (and searches find no history) for this long before the store is
    /// tried again, seconds.
    pub offline_retry_s: f64,
    /// How long a car waits for a passenger table another car claimed to create, seconds.
    pub claim_wait_s: f64,
    /// A creation claim this old whose table never appeared is taken over, seconds.
    pub claim_stale_s: f64,
}

impl StoreSettings {
    pub fn shipped() -> Result<StoreSettings, AssetError> {
        let s: StoreSettings = assets::parse_toml(assets::MEMORY_STORE)?;
        let bad = |m: &str| AssetError::Invalid {
            path: assets::MEMORY_STORE.0.into(),
            message: m.into(),
        };
        if s.index_threshold_rows == 0 || s.index_refresh_rows == 0 || s.index_partition_rows == 0 {
            return Err(bad("row counts must be positive"));
        }
        if !(s.consistency_interval_s >= 0.0 && s.consistency_interval_s <= 3600.0) {
            return Err(bad("consistency_interval_s must be in [0, 3600]"));
        }
        if !(s.claim_wait_s > 0.0 && s.claim_stale_s > s.claim_wait_s) {
            return Err(bad("claim_wait_s must be positive and below claim_stale_s"));
        }
        if !(s.offline_retry_s >= 0.0 && s.offline_retry_s <= 3600.0) {
            return Err(bad("offline_retry_s must be in [0, 3600]"));
        }
        if s.commit_retries == 0 {
            return Err(bad("commit_retries must be at least 1"));
        }
        if s.store_retry_timeout_s == 0 || s.store_retry_timeout_s > 600 {
            return Err(bad("store_retry_timeout_s must be in [1, 600]"));
        }
        Ok(s)
    }
}

/// The vector index's name in each passenger's table.
pub const VECTOR_INDEX: &str = "vector_idx";
/// More partitions than any index here has (LanceDB caps the probes at the count).
const PROBE_EVERY_PARTITION: usize = 1 << 20;
const TABLE_PREFIX: &str = "passenger_";

/// One remembered decision and, once the trip is over, how it went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryEntry {
    pub id: String,
    /// Unix time, milliseconds.
    pub created_at_ms: i64,
    pub instruction: String,
    pub scenario: Option<String>,
    pub weather: Option<String>,
    /// The scene as the policy understood it (D).
    pub scene: String,
    pub style: Option<String>,
    pub matrix: ActionMatrix,
    pub reasoning: String,
    /// 1-5, none until given (or when skipped).
    pub rating: Option<u8>,
    pub feedback: Option<String>,
    pub takeover: bool,
    /// A short JSON summary of the trip's metrics.
    pub metrics: Option<String>,
}

impl MemoryEntry {
    /// A new, unrated entry with a fresh id and the current time.
    pub fn new(instruction: &str, scene: &str, matrix: ActionMatrix, reasoning: &str) -> Self {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        MemoryEntry {
            id: new_id(now.as_nanos()),
            created_at_ms: now.as_millis() as i64,
            instruction: instruction.to_string(),
            scenario: None,
            weather: None,
            scene: scene.to_string(),
            style: None,
            matrix,
            reasoning: reasoning.to_string(),
            rating: None,
            feedback: None,
            takeover: false,
            metrics: None,
        }
    }

    pub fn to_history(&self) -> HistoryEntry {
        HistoryEntry {
            instruction: self.instruction.clone(),
            scene: self.scene.clone(),
            matrix: self.matrix,
            rating: self.rating,
            feedback: self.feedback.clone(),
        }
    }
}

fn new_id(nanos: u128) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static SEQ: AtomicU32 = AtomicU32::new(0);
    let seq = SEQ.fetch_add(1, Ordering::Relaxed);
    format!(
        "{:016x}{:04x}{:04x}",
        nanos as u64,
        std::process::id() & 0xffff,
        seq & 0xffff
    )
}

/// What a passenger said of a trip afterwards.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Outcome {
    pub rating: Option<u8>,
    pub feedback: Option<String>,
    pub takeover: bool,
    pub metrics: Option<String>,
}

/// An entry found by similarity.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Retrieved {
    pub entry: MemoryEntry,
    /// Cosine similarity of the instructions, -1..1.
    pub similarity: f32,
}

/// Where a write went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stored {
    /// In the memory database.
    Committed,
    /// In the car's local queue (the store could not take it); `waiting`
    /// writes of this passenger now wait there.
    Queued { waiting: usize },
}

/// What one passenger's upload of queued writes did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Synced {
    /// Entries added to the store.
    pub added: usize,
    /// Entries the store held already (an earlier upload cut off after its commit).
    pub already_there: usize,
    /// Ratings applied.
    pub outcomes: usize,
    /// Ratings of entries the store does not hold (dropped, logged).
    pub rejected: usize,
}

/// What a compaction did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Compacted {
    pub fragments_removed: usize,
    pub fragments_added: usize,
    pub versions_removed: usize,
    pub bytes_removed: u64,
}

/// Whether an error is another writer's commit winning a race (try again).
fn is_conflict(e: &lancedb::Error) -> bool {
    matches!(
        e,
        lancedb::Error::Lance {
            source: lance::Error::CommitConflict { .. }
                | lance::Error::RetryableCommitConflict { .. }
                | lance::Error::TooMuchWriteContention { .. }
                | lance::Error::IncompatibleTransaction { .. }
        }
    )
}

/// An error and its causes, one line.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let text = c.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        cause = c.source();
    }
    out
}

/// Whether an object-store error text says the store was not reached or
/// failed to answer (as opposed to a table that is damaged or not ours).
/// Phrases of reqwest/hyper and object_store, as this build reports them.
fn is_store_fault(text: &str) -> bool {
    const FAULTS: [&str; 15] = [
        "error sending request",
        "connection refused",
        "connection reset",
        "connection closed",
        "broken pipe",
        "unexpected eof",
        "incomplete message",
        "tcp connect error",
        "dns error",
        "timed out",
        "error trying to connect",
        "server error",
        "service unavailable",
        "internal server error",
        "retries",
    ];
    let lower = text.to_ascii_lowercase();
    FAULTS.iter().any(|f| lower.contains(f))
}

/// A memory database (a directory, or an object-store URI such as `s3://…`).
pub struct MemoryStore {
    /// Connected at open, or (an object store that did not answer then) at
    /// the first operation that finds it reachable.
    db: tokio::sync::OnceCell<lancedb::Connection>,
    uri: String,
    location: MemoryLocation,
    /// Writes that could not reach an object store wait here (none for a local directory).
    queue: Option<WriteQueue>,
    embedder: Arc<dyn Embedder>,
    /// Tables already opened and checked (opening costs more than a search).
    open_tables: std::sync::Mutex<HashMap<String, lancedb::Table>>,
    /// Rows already read or written, per table (see `RowCache`).
    row_cache: std::sync::Mutex<HashMap<String, RowCache>>,
    settings: StoreSettings,
    /// Until when the store counts as out of reach (after a failed write).
    offline_until: std::sync::Mutex<Option<std::time::Instant>>,
    /// Who creates a passenger's table on an object store (none for a directory).
    claims: Option<Claims>,
}

/// One search result before its row is read.
struct Hit {
    id: String,
    row_id: u64,
    distance: f32,
}

/// Entries this store has read or written, valid for one version of their
/// table. With them a search asks LanceDB only for the nearest ids: taking
/// the 18 columns of five rows costs about 0.1 ms a column, a third of a
/// top-5 query at 10 000 rows (measured with `examples/lance_probe.rs`). Any
/// commit to the table (another process rating a trip, an index update) gives
/// it a new version and empties the cache, so a cached row is never staler
/// than LanceDB's own view (`consistency_interval_s`); this store's own writes
/// are applied to the cache when they are the only commit since.
#[derive(Debug, Default)]
struct RowCache {
    version: u64,
    rows: HashMap<String, MemoryEntry>,
}

impl RowCache {
    /// Brings the cache to table `version` (emptied when it held an older
    /// one) and says whether it now stands for that version; a cache already
    /// past it (a newer view seen by another task) stays as it is.
    fn at(&mut self, version: u64) -> bool {
        if self.version < version {
            self.rows.clear();
            self.version = version;
        }
        self.version == version
    }
}

const MATRIX_COLUMNS: [&str; 6] = ["kp", "ki", "kd", "w_lat", "w_heading", "w_steer"];

fn schema(dim: usize, embedder: &str, passenger: &str) -> SchemaRef {
    let mut fields = vec![
        Field::new("id", DataType::Utf8, false),
        Field::new("created_at_ms", DataType::Int64, false),
        Field::new("instruction", DataType::Utf8, false),
        Field::new("scenario", DataType::Utf8, true),
        Field::new("weather", DataType::Utf8, true),
        Field::new("scene", DataType::Utf8, false),
        Field::new("style", DataType::Utf8, true),
    ];
    fields.extend(
        MATRIX_COLUMNS
            .iter()
            .map(|c| Field::new(*c, DataType::Float64, false)),
    );
    fields.extend([
        Field::new("reasoning", DataType::Utf8, false),
        Field::new("rating", DataType::Int32, true),
        Field::new("feedback", DataType::Utf8, true),
        Field::new("takeover", DataType::Boolean, false),
        Field::new("metrics", DataType::Utf8, true),
        Field::new(
            "vector",
            DataType::FixedSizeList(
                Arc::new(Field::new("item", DataType::Float32, true)),
                dim as i32,
            ),
            false,
        ),
    ]);
    let meta = HashMap::from([
        (META_VERSION.to_string(), SCHEMA_VERSION.to_string()),
        (META_EMBEDDER.to_string(), embedder.to_string()),
        (META_PASSENGER.to_string(), passenger.to_string()),
    ]);
    Arc::new(Schema::new_with_metadata(fields, meta))
}

fn to_batch(
    schema: &SchemaRef,
    entries: &[MemoryEntry],
    vectors: Vec<Vec<f32>>,
    dim: usize,
) -> Result<RecordBatch, ArrowError> {
    let s = |f: fn(&MemoryEntry) -> &str| {
        Arc::new(StringArray::from_iter_values(entries.iter().map(f))) as Arc<dyn Array>
    };
    let o = |f: fn(&MemoryEntry) -> Option<&str>| {
        Arc::new(entries.iter().map(f).collect::<StringArray>()) as Arc<dyn Array>
    };
    let mut cols: Vec<Arc<dyn Array>> = vec![
        s(|e| &e.id),
        Arc::new(Int64Array::from_iter_values(
            entries.iter().map(|e| e.created_at_ms),
        )),
        s(|e| &e.instruction),
        o(|e| e.scenario.as_deref()),
        o(|e| e.weather.as_deref()),
        s(|e| &e.scene),
        o(|e| e.style.as_deref()),
    ];
    for c in MATRIX_COLUMNS {
        cols.push(Arc::new(Float64Array::from_iter_values(
            entries.iter().map(|e| matrix_value(&e.matrix, c)),
        )));
    }
    cols.extend([
        s(|e| &e.reasoning),
        Arc::new(
            entries
                .iter()
                .map(|e| e.rating.map(i32::from))
                .collect::<Int32Array>(),
        ) as Arc<dyn Array>,
        o(|e| e.feedback.as_deref()),
        Arc::new(BooleanArray::from(
            entries.iter().map(|e| e.takeover).collect::<Vec<_>>(),
        )),
        o(|e| e.metrics.as_deref()),
        Arc::new(
            FixedSizeListArray::from_iter_primitive::<Float32Type, _, _>(
                vectors
                    .into_iter()
                    .map(|v| Some(v.into_iter().map(Some).collect::<Vec<_>>())),
                dim as i32,
            ),
        ),
    ]);
    RecordBatch::try_new(schema.clone(), cols)
}

fn matrix_value(m: &ActionMatrix, c: &str) -> f64 {
    match c {
        "kp" => m.kp,
        "ki" => m.ki,
        "kd" => m.kd,
        "w_lat" => m.w_lat,
        "w_heading" => m.w_heading,
        _ => m.w_steer,
    }
}

/// Reads rows back; a column of the wrong type is a clear error, not a zero.
fn from_batch(b: &RecordBatch) -> Result<Vec<MemoryEntry>, String> {
    fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T, String> {
        b.column_by_name(name)
            .ok_or_else(|| format!("column '{name}' is missing"))?
            .as_any()
            .downcast_ref::<T>()
            .ok_or_else(|| format!("column '{name}' has the wrong type"))
    }
    let text = |name: &str| col::<StringArray>(b, name);
    let id = text("id")?;
    let created = col::<Int64Array>(b, "created_at_ms")?;
    let instruction = text("instruction")?;
    let scenario = text("scenario")?;
    let weather = text("weather")?;
    let scene = text("scene")?;
    let style = text("style")?;
    let m: Vec<&Float64Array> = MATRIX_COLUMNS
        .iter()
        .map(|c| col::<Float64Array>(b, c))
        .collect::<Result<_, _>>()?;
    let reasoning = text("reasoning")?;
    let rating = col::<Int32Array>(b, "rating")?;
    let feedback = text("feedback")?;
    let takeover = col::<BooleanArray>(b, "takeover")?;
    let metrics = text("metrics")?;
    let opt = |a: &StringArray, i: usize| (!a.is_null(i)).then(|| a.value(i).to_string());
    (0..b.num_rows())
        .map(|i| {
            let r = (!rating.is_null(i)).then(|| rating.value(i));
            let rating = match r {
                None => None,
                Some(r @ 1..=5) => Some(r as u8),
                Some(r) => return Err(format!("row {}: rating {r} outside 1-5", id.value(i))),
            };
            Ok(MemoryEntry {
                id: id.value(i).to_string(),
                created_at_ms: created.value(i),
                instruction: instruction.value(i).to_string(),
                scenario: opt(scenario, i),
                weather: opt(weather, i),
                scene: scene.value(i).to_string(),
                style: opt(style, i),
                matrix: ActionMatrix {
                    kp: m[0].value(i),
                    ki: m[1].value(i),
                    kd: m[2].value(i),
                    w_lat: m[3].value(i),
                    w_heading: m[4].value(i),
                    w_steer: m[5].value(i),
                },
                reasoning: reasoning.value(i).to_string(),
                rating,
                feedback: opt(feedback, i),
                takeover: takeover.value(i),
                metrics: opt(metrics, i),
            })
        })
        .collect()
}

/// A SQL string literal (single quotes doubled).
fn sql_text(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''").replace('\0', ""))
}

/// Ids we generate are hex; anything else never reaches a filter.
fn check_id(id: &str) -> Result<&str, MemoryError> {
    if !id.is_empty() && id.len() <= 64 && id.chars().all(|c| c.is_ascii_hexdigit()) {
        Ok(id)
    } else {
        Err(MemoryError::BadId(id.chars().take(80).collect()))
    }
}

/// `id IN ('…', …)` for ids checked to be ids.
fn id_filter<'a>(ids: impl IntoIterator<Item = &'a str>) -> Result<String, MemoryError> {
    let listed: Vec<String> = ids
        .into_iter()
        .map(|id| check_id(id).map(sql_text))
        .collect::<Result<_, _>>()?;
    Ok(format!("id IN ({})", listed.join(", ")))
}

fn scenario_filter(s: &str) -> Result<String, MemoryError> {
    if s.chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        Ok(format!("scenario = {}", sql_text(s)))
    } else {
        Err(MemoryError::BadFilter(s.chars().take(80).collect()))
    }
}

impl MemoryStore {
    /// Opens (creating when absent) the memory database at `uri` (a
    /// directory, or an object-store URI configured by `AWS_*` variables),
    /// without a local queue.
    pub async fn open(uri: &str, embedder: Arc<dyn Embedder>) -> Result<MemoryStore, MemoryError> {
        let location = MemoryLocation::parse(uri, None)?;
        MemoryStore::open_at(&location, embedder, None).await
    }

    /// Opens the memory at `location`. For an object store, `queue_dir` is
    /// where the car keeps what it could not upload (a subdirectory per
    /// store); writes to a store that cannot be reached then wait there.
    pub async fn open_at(
        location: &MemoryLocation,
        embedder: Arc<dyn Embedder>,
        queue_dir: Option<&std::path::Path>,
    ) -> Result<MemoryStore, MemoryError> {
        let uri = location.uri().to_string();
        let open_error = |why: String| MemoryError::Open {
            uri: uri.clone(),
            why: location.redact(&why),
        };
        let settings = StoreSettings::shipped().map_err(|e| open_error(e.to_string()))?;
        if location.is_local()
            && let Err(e) = std::fs::create_dir_all(&uri)
        {
            return Err(open_error(e.to_string()));
        }
        let queue = match queue_dir {
            Some(dir) if !location.is_local() => {
                Some(WriteQueue::new(dir.join(location.queue_key())))
            }
            _ => None,
        };
        let claims = Claims::of(
            location,
            settings.store_max_retries,
            std::time::Duration::from_secs(settings.store_retry_timeout_s),
        )
        .map_err(open_error)?;
        let store = MemoryStore {
            claims,
            db: tokio::sync::OnceCell::new(),
            uri,
            location: location.clone(),
            queue,
            embedder,
            open_tables: std::sync::Mutex::new(HashMap::new()),
            row_cache: std::sync::Mutex::new(HashMap::new()),
            settings,
            offline_until: std::sync::Mutex::new(None),
        };
        match store.db().await {
            Ok(_) => {}
            // A car whose fleet store is out of reach still drives: its writes
            // queue, and the connection is made when the store answers.
            Err(e @ MemoryError::Unreachable { .. }) if store.queue.is_some() => {
                tracing::warn!("memory: {e}");
                store.mark_offline(true);
            }
            Err(e) => return Err(e),
        }
        Ok(store)
    }

    /// The LanceDB connection, made on first use.
    async fn db(&self) -> Result<&lancedb::Connection, MemoryError> {
        self.db
            .get_or_try_init(|| async {
                let mut connect = lancedb::connect(&self.uri).read_consistency_interval(
                    std::time::Duration::from_secs_f64(self.settings.consistency_interval_s),
                );
                if !self.location.is_local() {
                    connect = connect
                        .storage_option(
                            "client_max_retries",
                            self.settings.store_max_retries.to_string(),
                        )
                        .storage_option(
                            "client_retry_timeout",
                            self.settings.store_retry_timeout_s.to_string(),
                        );
                    for (k, v) in self.location.storage_options() {
                        connect = connect.storage_option(k, v);
                    }
                }
                connect.execute().await.map_err(|e| {
                    self.fault_or(&e, |why| MemoryError::Open {
                        uri: self.uri.clone(),
                        why,
                    })
                })
            })
            .await
    }

    /// Why the store is not tried now, if it failed a write within
    /// `offline_retry_s` (the car then does not wait on it for every write).
    fn offline(&self) -> Option<MemoryError> {
        let until = (*self.offline_until.lock().ok()?)?;
        let now = std::time::Instant::now();
        (now < until).then(|| MemoryError::Unreachable {
            uri: self.uri.clone(),
            why: format!(
                "it failed a write moments ago; tried again in {:.0} s",
                (until - now).as_secs_f64()
            ),
        })
    }

    fn mark_offline(&self, offline: bool) {
        if let Ok(mut u) = self.offline_until.lock() {
            *u = offline.then(|| {
                std::time::Instant::now()
                    + std::time::Duration::from_secs_f64(self.settings.offline_retry_s)
            });
        }
    }

    /// Replaces the housekeeping and indexing settings (tests and benches
    /// that need another schedule than `assets/memory/store.toml`'s).
    pub fn with_settings(mut self, settings: StoreSettings) -> MemoryStore {
        self.settings = settings;
        self
    }

    pub fn settings(&self) -> &StoreSettings {
        &self.settings
    }

    pub fn uri(&self) -> &str {
        &self.uri
    }

    pub fn embedder(&self) -> &dyn Embedder {
        self.embedder.as_ref()
    }

    fn table_name(user: &str) -> Result<String, MemoryError> {
        Ok(format!("{TABLE_PREFIX}{}", validate_name(user)?))
    }

    fn expected_schema(&self, user: &str) -> SchemaRef {
        schema(self.embedder.dim(), self.embedder.name(), user)
    }

    /// Passengers that have a memory here.
    pub async fn passengers(&self) -> Result<Vec<String>, MemoryError> {
        // Page by page (a fleet's store may hold thousands of tables).
        const PAGE: u32 = 500;
        let mut out = Vec::new();
        let mut after: Option<String> = None;
        loop {
            let mut q = self.db().await?.table_names().limit(PAGE);
            if let Some(a) = &after {
                q = q.start_after(a.clone());
            }
            let names = q.execute().await.map_err(|e| self.db_error("", e))?;
            let full = names.len() == PAGE as usize;
            after = names.last().cloned();
            out.extend(
                names
                    .into_iter()
                    .filter_map(|n| n.strip_prefix(TABLE_PREFIX).map(str::to_string)),
            );
            if !full {
                break;
            }
        }
        if self.location.is_local() {
            return Ok(out);
        }
        // Some object stores (SeaweedFS) keep a dropped table's empty
        // "directories" and list them; a passenger is one whose table opens.
        use futures::StreamExt;
        let db = self.db().await?;
        let checked: Vec<(String, bool)> = futures::stream::iter(out)
            .map(|p| async move {
                let name = format!("{TABLE_PREFIX}{p}");
                let gone = matches!(
                    db.open_table(&name).execute().await,
                    Err(lancedb::Error::TableNotFound { .. })
                );
                (p, !gone)
            })
            .buffered(16)
            .collect()
            .await;
        Ok(checked
            .into_iter()
            .filter_map(|(p, there)| there.then_some(p))
            .collect())
    }

    /// An error's text, redacted: `Unreachable` when it says an object
    /// store was not reached or did not answer, else what `otherwise` makes.
    fn fault_or(
        &self,
        e: &dyn std::error::Error,
        otherwise: impl FnOnce(String) -> MemoryError,
    ) -> MemoryError {
        let why = self.location.redact(&error_chain(e));
        if !self.location.is_local() && is_store_fault(&why) {
            MemoryError::Unreachable {
                uri: self.uri.clone(),
                why,
            }
        } else {
            otherwise(why)
        }
    }

    fn db_error(&self, user: &str, e: lancedb::Error) -> MemoryError {
        let damaged = matches!(
            e,
            lancedb::Error::TableCorrupted { .. } | lancedb::Error::Lance { .. }
        );
        self.fault_or(&e, |why| {
            if damaged {
                self.corrupt(user, why)
            } else {
                MemoryError::Database {
                    user: user.to_string(),
                    why,
                }
            }
        })
    }

    /// Opens a passenger's table and checks that it is ours, of a version we
    /// read, written with the embedder in use. `None` when there is none yet.
    async fn table(&self, user: &str) -> Result<Option<lancedb::Table>, MemoryError> {
        let name = Self::table_name(user)?;
        if let Some(t) = self.cached(&name) {
            return Ok(Some(t));
        }
        let t = match self.db().await?.open_table(&name).execute().await {
            Ok(t) => t,
            Err(lancedb::Error::TableNotFound { .. }) => return Ok(None),
            Err(e) => return Err(self.db_error(user, e)),
        };
        let found = t.schema().await.map_err(|e| self.db_error(user, e))?;
        self.check_schema(user, &found)?;
        self.remember_table(&name, Some(&t));
        Ok(Some(t))
    }

    fn cached(&self, name: &str) -> Option<lancedb::Table> {
        self.open_tables
            .lock()
            .ok()
            .and_then(|m| m.get(name).cloned())
    }

    /// Caches an opened table, or (with `None`) forgets it after a drop or overwrite.
    fn remember_table(&self, name: &str, t: Option<&lancedb::Table>) {
        if let Ok(mut m) = self.open_tables.lock() {
            match t {
                Some(t) => m.insert(name.to_string(), t.clone()),
                None => m.remove(name),
            };
        }
    }

    /// The cached entries among `ids` at table `version`, and the ids not cached.
    fn cached_rows(
        &self,
        name: &str,
        version: u64,
        ids: &[String],
    ) -> (HashMap<String, MemoryEntry>, Vec<String>) {
        let mut found = HashMap::new();
        let mut missing = Vec::new();
        let Ok(mut caches) = self.row_cache.lock() else {
            return (found, ids.to_vec());
        };
        let cache = caches.entry(name.to_string()).or_default();
        if !cache.at(version) {
            return (found, ids.to_vec());
        }
        for id in ids {
            match cache.rows.get(id) {
                Some(e) => {
                    found.insert(id.clone(), e.clone());
                }
                None => missing.push(id.clone()),
            }
        }
        (found, missing)
    }

    /// Keeps rows read at table `version` (a cache of an older version is
    /// replaced; rows older than the cache are not kept).
    fn cache_rows(&self, name: &str, version: u64, rows: &[MemoryEntry]) {
        if let Ok(mut caches) = self.row_cache.lock() {
            let cache = caches.entry(name.to_string()).or_default();
            if cache.at(version) {
                for e in rows {
                    cache.rows.insert(e.id.clone(), e.clone());
                }
            }
        }
    }

    /// How many of a passenger's entries the row cache holds.
    pub fn cached_entries(&self, user: &str) -> usize {
        let Ok(name) = Self::table_name(user) else {
            return 0;
        };
        self.row_cache
            .lock()
            .ok()
            .and_then(|c| c.get(&name).map(|c| c.rows.len()))
            .unwrap_or(0)
    }

    /// Applies this store's own commit, which made table version `committed`,
    /// to the cache; when some other commit came in between (or the version is
    /// unknown, 0), the cache is emptied instead.
    fn cache_own_write(
        &self,
        name: &str,
        committed: u64,
        apply: impl FnOnce(&mut HashMap<String, MemoryEntry>),
    ) {
        if let Ok(mut caches) = self.row_cache.lock() {
            match caches.get_mut(name) {
                Some(cache) if committed != 0 && cache.version + 1 == committed => {
                    apply(&mut cache.rows);
                    cache.version = committed;
                }
                _ => {
                    caches.remove(name);
                }
            }
        }
    }

    fn forget_cached_rows(&self, name: &str) {
        if let Ok(mut caches) = self.row_cache.lock() {
            caches.remove(name);
        }
    }

    fn check_schema(&self, user: &str, found: &Schema) -> Result<(), MemoryError> {
        let meta = found.metadata();
        let Some(version) = meta.get(META_VERSION) else {
            return Err(MemoryError::Foreign {
                user: user.to_string(),
                why: "it carries no drivetune schema version".into(),
            });
        };
        let version: u32 = version.parse().map_err(|_| MemoryError::Foreign {
            user: user.to_string(),
            why: format!("schema version '{version}' is not a number"),
        })?;
        if version > SCHEMA_VERSION {
            return Err(MemoryError::NewerSchema {
                user: user.to_string(),
                found: version,
                supported: SCHEMA_VERSION,
            });
        }
        // Version 1 is the first layout: nothing older exists to migrate yet.
        // A future version 2 adds its migration here, before the checks below.
        if meta.get(META_PASSENGER).map(String::as_str) != Some(user) {
            return Err(MemoryError::Foreign {
                user: user.to_string(),
                why: format!(
                    "it belongs to passenger '{}'",
                    meta.get(META_PASSENGER).map_or("?", String::as_str)
                ),
            });
        }
        let stored = meta.get(META_EMBEDDER).cloned().unwrap_or_default();
        if stored != self.embedder.name() {
            return Err(MemoryError::EmbedderMismatch {
                user: user.to_string(),
                stored,
                current: self.embedder.name().to_string(),
            });
        }
        let expected = self.expected_schema(user);
        for f in expected.fields() {
            match found.field_with_name(f.name()) {
                Ok(g) if g.data_type() == f.data_type() => {}
                Ok(g) => {
                    return Err(MemoryError::Foreign {
                        user: user.to_string(),
                        why: format!(
                            "column '{}' is {:?}, expected {:?}",
                            f.name(),
                            g.data_type(),
                            f.data_type()
                        ),
                    });
                }
                Err(_) => {
                    return Err(MemoryError::Foreign {
                        user: user.to_string(),
                        why: format!("column '{}' is missing", f.name()),
                    });
                }
            }
        }
        Ok(())
    }

    fn batch(&self, user: &str, entries: &[MemoryEntry]) -> Result<RecordBatch, MemoryError> {
        let vectors = entries
            .iter()
            .map(|e| self.embedder.embed(&e.instruction))
            .collect::<Result<Vec<_>, _>>()?;
        to_batch(
            &self.expected_schema(user),
            entries,
            vectors,
            self.embedder.dim(),
        )
        .map_err(|e| MemoryError::Database {
            user: user.to_string(),
            why: e.to_string(),
        })
    }

    /// Appends entries in one commit: after a crash either all of them are
    /// there or none, and every earlier entry is intact (Lance commits a new
    /// manifest only when the data files are written).
    ///
    /// On an object store with a local queue, a write the store does not take
    /// (unreachable, or failing mid-way) is kept in the queue instead and the
    /// call still succeeds: the ride goes on, and the next write (or `sync`)
    /// uploads what waits, earlier writes first.
    pub async fn add(&self, user: &str, entries: &[MemoryEntry]) -> Result<Stored, MemoryError> {
        if entries.is_empty() {
            return Ok(Stored::Committed);
        }
        for e in entries {
            check_id(&e.id)?;
            if let Some(r) = e.rating
                && !(1..=5).contains(&r)
            {
                return Err(MemoryError::BadRating(r));
            }
        }
        let writes = || {
            entries
                .iter()
                .map(|e| QueuedWrite::Add {
                    entry: Box::new(e.clone()),
                })
                .collect::<Vec<_>>()
        };
        if let Some(queued) = self.upload_before(user, &writes).await? {
            return Ok(queued);
        }
        let r = self.add_now(user, entries).await;
        self.settle(user, r, &writes)
    }

    /// A write's result: a store fault sends it to the queue (and marks the
    /// store offline for a while); success marks it reachable again.
    fn settle(
        &self,
        user: &str,
        r: Result<(), MemoryError>,
        writes: &(dyn Fn() -> Vec<QueuedWrite> + Sync),
    ) -> Result<Stored, MemoryError> {
        match r {
            Ok(()) => {
                self.mark_offline(false);
                Ok(Stored::Committed)
            }
            Err(e) if self.queues(&e) => {
                self.mark_offline(true);
                self.enqueue(user, &writes(), &e)
            }
            Err(e) => Err(e),
        }
    }

    /// Writes through to the store, or says why not.
    async fn add_now(&self, user: &str, entries: &[MemoryEntry]) -> Result<(), MemoryError> {
        let batch = self.batch(user, entries)?;
        let name = Self::table_name(user)?;
        let table = match self.table(user).await? {
            Some(t) => {
                let done = self
                    .retrying(user, || t.add(batch.clone()).execute())
                    .await?;
                self.cache_own_write(&name, done.version, |rows| {
                    for e in entries {
                        rows.insert(e.id.clone(), e.clone());
                    }
                });
                self.compact_when_due(user, &t, done.version).await;
                t
            }
            None => {
                self.forget_cached_rows(&name);
                let t = match self.create(user, &name, batch.clone()).await? {
                    Some(t) => t,
                    // Another car created it: append to theirs.
                    None => {
                        let t = self.await_table(user).await?;
                        self.retrying(user, || t.add(batch.clone()).execute())
                            .await?;
                        self.forget_cached_rows(&name);
                        t
                    }
                };
                self.remember_table(&name, Some(&t));
                t
            }
        };
        self.index_when_large(user, &table).await
    }

    /// Creates a passenger's table with its first rows; `None` when another
    /// writer creates it (it claimed the creation, or got there first).
    async fn create(
        &self,
        user: &str,
        name: &str,
        batch: RecordBatch,
    ) -> Result<Option<lancedb::Table>, MemoryError> {
        if let Some(claims) = &self.claims {
            let stale = std::time::Duration::from_secs_f64(self.settings.claim_stale_s);
            let claim = claims
                .claim(name, stale)
                .await
                .map_err(|e| self.store_error(user, &e))?;
            if claim == Claim::Taken {
                return Ok(None);
            }
        }
        match self.db().await?.create_table(name, batch).execute().await {
            Ok(t) => Ok(Some(t)),
            Err(lancedb::Error::TableAlreadyExists { .. }) => Ok(None),
            Err(e) => Err(self.db_error(user, e)),
        }
    }

    /// Waits for a table another car creates (up to `claim_wait_s`).
    async fn await_table(&self, user: &str) -> Result<lancedb::Table, MemoryError> {
        let name = Self::table_name(user)?;
        let wait = std::time::Duration::from_secs_f64(self.settings.claim_wait_s);
        let start = std::time::Instant::now();
        loop {
            self.remember_table(&name, None);
            if let Some(t) = self.table(user).await? {
                return Ok(t);
            }
            if start.elapsed() > wait {
                return Err(MemoryError::Database {
                    user: user.to_string(),
                    why: format!(
                        "another car claimed the creation of this passenger's memory and it did not appear within {:.0} s",
                        wait.as_secs_f64()
                    ),
                });
            }
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
    }

    /// An object-store error of our own requests (the creation claim).
    fn store_error(&self, user: &str, e: &object_store::Error) -> MemoryError {
        self.fault_or(e, |why| MemoryError::Database {
            user: user.to_string(),
            why,
        })
    }

    /// Whether a failed write goes to the local queue instead of the caller:
    /// only with a queue, and only for the store's faults, not the request's.
    fn queues(&self, e: &MemoryError) -> bool {
        self.queue.is_some()
            && matches!(
                e,
                MemoryError::Unreachable { .. }
                    | MemoryError::Database { .. }
                    | MemoryError::Corrupt { .. }
            )
    }

    fn enqueue(
        &self,
        user: &str,
        writes: &[QueuedWrite],
        cause: &MemoryError,
    ) -> Result<Stored, MemoryError> {
        let Some(q) = &self.queue else {
            return Err(MemoryError::Database {
                user: user.to_string(),
                why: cause.to_string(),
            });
        };
        let lock = q.lock(user)?;
        let waiting = q.push(&lock, user, writes)?;
        tracing::warn!(
            "memory of {user}: kept {} write(s) in the local queue ({waiting} waiting): {cause}",
            writes.len()
        );
        Ok(Stored::Queued { waiting })
    }

    /// Uploads what waits for `user` before a new write. When the store
    /// still does not take it, the new write joins the queue behind it (so
    /// the store sees the car's writes in order) and its place is returned.
    async fn upload_before(
        &self,
        user: &str,
        writes: &(dyn Fn() -> Vec<QueuedWrite> + Sync),
    ) -> Result<Option<Stored>, MemoryError> {
        if self.queue.is_some()
            && let Some(e) = self.offline()
        {
            return self.enqueue(user, &writes(), &e).map(Some);
        }
        if self.pending(user)? == 0 {
            return Ok(None);
        }
        match self.upload(user).await {
            Ok(_) => Ok(None),
            Err(e) if self.queues(&e) => {
                self.mark_offline(true);
                self.enqueue(user, &writes(), &e).map(Some)
            }
            Err(e) => Err(e),
        }
    }

    /// How many writes for `user` wait in the local queue.
    pub fn pending(&self, user: &str) -> Result<usize, MemoryError> {
        match &self.queue {
            Some(q) => Ok(q.pending(user)?.len()),
            None => Ok(0),
        }
    }

    /// Uploads one passenger's queue, exactly once: entries the store holds
    /// already (an upload cut off after its commit) are not added again.
    async fn upload(&self, user: &str) -> Result<Synced, MemoryError> {
        let mut synced = Synced::default();
        let Some(q) = &self.queue else {
            return Ok(synced);
        };
        let lock = q.lock(user)?;
        let writes = q.pending(user)?;
        let mut done = 0;
        let result = async {
            let mut i = 0;
            while i < writes.len() {
                // A run of adds goes up in one commit.
                let run: Vec<MemoryEntry> = writes[i..]
                    .iter()
                    .map_while(|w| match w {
                        QueuedWrite::Add { entry } => Some((**entry).clone()),
                        QueuedWrite::Outcome { .. } => None,
                    })
                    .collect();
                if run.is_empty() {
                    if let QueuedWrite::Outcome {
                        id,
                        rating,
                        feedback,
                        takeover,
                        metrics,
                    } = &writes[i]
                    {
                        let o = Outcome {
                            rating: *rating,
                            feedback: feedback.clone(),
                            takeover: *takeover,
                            metrics: metrics.clone(),
                        };
                        match self.record_outcome_now(user, id, &o).await {
                            Ok(()) => synced.outcomes += 1,
                            Err(MemoryError::NoEntry { .. }) => {
                                tracing::warn!(
                                    "memory of {user}: dropped a queued rating of {id}, which the store does not hold"
                                );
                                synced.rejected += 1;
                            }
                            Err(e) => return Err(e),
                        }
                    }
                    i += 1;
                } else {
                    let held = self.ids_held(user, &run).await?;
                    let fresh: Vec<MemoryEntry> =
                        run.iter().filter(|e| !held.contains(&e.id)).cloned().collect();
                    if !fresh.is_empty() {
                        self.add_now(user, &fresh).await?;
                    }
                    synced.added += fresh.len();
                    synced.already_there += run.len() - fresh.len();
                    i += run.len();
                }
                done = i;
            }
            Ok(())
        }
        .await;
        q.drop_first(&lock, user, done)?;
        result.map(|_| synced)
    }

    /// Which of `entries`' ids the store holds.
    async fn ids_held(
        &self,
        user: &str,
        entries: &[MemoryEntry],
    ) -> Result<std::collections::HashSet<String>, MemoryError> {
        let Some(t) = self.table(user).await? else {
            return Ok(Default::default());
        };
        let mut held = std::collections::HashSet::new();
        for chunk in entries.chunks(200) {
            let q = t
                .query()
                .only_if(id_filter(chunk.iter().map(|e| e.id.as_str()))?)
                .select(Select::columns(&["id"]));
            for b in self.batches(user, q).await? {
                if let Some(ids) = b
                    .column_by_name("id")
                    .and_then(|c| c.as_any().downcast_ref::<StringArray>())
                {
                    held.extend((0..ids.len()).map(|i| ids.value(i).to_string()));
                }
            }
        }
        Ok(held)
    }

    /// Uploads every passenger's queued writes; a passenger whose upload
    /// fails keeps the rest of their queue and the others go on.
    pub async fn sync(&self) -> Result<Vec<(String, Result<Synced, MemoryError>)>, MemoryError> {
        let Some(q) = &self.queue else {
            return Ok(vec![]);
        };
        let mut out = Vec::new();
        for user in q.users()? {
            let r = self.upload(&user).await;
            out.push((user, r));
        }
        Ok(out)
    }

    /// Runs a commit, again after a conflict with another writer's commit
    /// (with a doubling, jittered wait), up to `commit_retries` times.
    async fn retrying<T, F, Fut>(&self, user: &str, mut commit: F) -> Result<T, MemoryError>
    where
        F: FnMut() -> Fut,
        Fut: std::future::Future<Output = lancedb::Result<T>>,
    {
        let mut wait_ms = 20u64;
        let mut tries = 0;
        loop {
            tries += 1;
            match commit().await {
                Ok(v) => return Ok(v),
                Err(e) if tries < self.settings.commit_retries && is_conflict(&e) => {
                    tracing::info!("memory of {user}: commit conflict, try {tries}: {e}");
                    let jitter = (SystemTime::now()
                        .duration_since(UNIX_EPOCH)
                        .unwrap_or_default()
                        .subsec_nanos() as u64)
                        % wait_ms.max(1);
                    tokio::time::sleep(std::time::Duration::from_millis(wait_ms + jitter)).await;
                    wait_ms = (wait_ms * 2).min(2000);
                }
                Err(e) => return Err(self.db_error(user, e)),
            }
        }
    }

    /// Compacts when this writer's commit made a version the schedule names.
    /// Housekeeping never fails a write: a failed compaction is logged.
    async fn compact_when_due(&self, user: &str, table: &lancedb::Table, version: u64) {
        let every = self.settings.compact_every_versions;
        if every == 0 || version == 0 || !version.is_multiple_of(every) {
            return;
        }
        let keep = std::time::Duration::from_secs(self.settings.keep_versions_s);
        match self.compact_table(user, table, keep).await {
            Ok(c) => tracing::info!("memory of {user}: compacted at version {version}: {c:?}"),
            Err(e) => tracing::warn!("memory of {user}: compaction at version {version}: {e}"),
        }
    }

    /// Merges a passenger's small data files and removes table versions
    /// older than `keep` (and the files only they used).
    pub async fn compact(
        &self,
        user: &str,
        keep: std::time::Duration,
    ) -> Result<Compacted, MemoryError> {
        let Some(t) = self.table(user).await? else {
            return Ok(Compacted::default());
        };
        self.compact_table(user, &t, keep).await
    }

    async fn compact_table(
        &self,
        user: &str,
        t: &lancedb::Table,
        keep: std::time::Duration,
    ) -> Result<Compacted, MemoryError> {
        let name = Self::table_name(user)?;
        let compacted = self
            .retrying(user, || {
                t.optimize(lancedb::table::OptimizeAction::Compact {
                    options: lancedb::table::CompactionOptions::default(),
                    remap_options: None,
                })
            })
            .await?;
        let older_than =
            lancedb::table::Duration::from_std(keep).unwrap_or(lancedb::table::Duration::MAX);
        let pruned = t
            .optimize(lancedb::table::OptimizeAction::Prune {
                older_than: Some(older_than),
                // Files no manifest names may belong to another car's commit in flight.
                delete_unverified: Some(false),
                error_if_tagged_old_versions: Some(false),
            })
            .await
            .map_err(|e| self.db_error(user, e))?;
        self.forget_cached_rows(&name);
        let c = compacted.compaction.unwrap_or_default();
        let p = pruned.prune.unwrap_or_default();
        Ok(Compacted {
            fragments_removed: c.fragments_removed,
            fragments_added: c.fragments_added,
            versions_removed: p.old_versions as usize,
            bytes_removed: p.bytes_removed,
        })
    }

    /// Builds the vector index once a table reaches `index_threshold_rows`, and
    /// folds newly added rows into it once `index_refresh_rows` wait outside.
    async fn index_when_large(
        &self,
        user: &str,
        table: &lancedb::Table,
    ) -> Result<(), MemoryError> {
        let db = |e| self.db_error(user, e);
        let rows = table.count_rows(None).await.map_err(db)?;
        if rows < self.settings.index_threshold_rows {
            return Ok(());
        }
        let stats = table.index_stats(VECTOR_INDEX).await.map_err(db)?;
        // An index of another kind under our name (an earlier drivetune built
        // IVF-PQ with L2 distance, which is approximate) is rebuilt as ours.
        let ours = |s: &lancedb::index::IndexStatistics| {
            s.index_type == lancedb::index::IndexType::IvfFlat
                && s.distance_type == Some(DistanceType::Cosine)
        };
        match stats {
            Some(stats) if !ours(&stats) => {
                tracing::info!(
                    "memory of {user}: replacing a {:?} / {:?} vector index with IVF-flat / cosine",
                    stats.index_type,
                    stats.distance_type
                );
                self.build_index(user, table, rows).await
            }
            Some(stats) if stats.num_unindexed_rows < self.settings.index_refresh_rows => Ok(()),
            Some(stats) => {
                tracing::info!(
                    "memory of {user}: folding {} new rows into the vector index",
                    stats.num_unindexed_rows
                );
                table
                    .optimize(lancedb::table::OptimizeAction::Index(
                        lancedb::table::OptimizeOptions::append(),
                    ))
                    .await
                    .map(|_| ())
                    .map_err(db)
            }
            None => {
                tracing::info!("memory of {user}: {rows} rows, building the vector index");
                self.build_index(user, table, rows).await
            }
        }
    }

    /// (Re)builds the IVF-flat cosine index over a table of `rows` rows.
    async fn build_index(
        &self,
        user: &str,
        table: &lancedb::Table,
        rows: usize,
    ) -> Result<(), MemoryError> {
        let partitions = rows.div_ceil(self.settings.index_partition_rows).max(1);
        let ivf = lancedb::index::vector::IvfFlatIndexBuilder::default()
            .distance_type(DistanceType::Cosine)
            .num_partitions(partitions as u32);
        table
            .create_index(&["vector"], lancedb::index::Index::IvfFlat(ivf))
            .name(VECTOR_INDEX.to_string())
            .replace(true)
            .execute()
            .await
            .map_err(|e| self.db_error(user, e))
    }

    /// How many rows the vector index covers and how many wait outside it;
    /// `None` while the table is small enough to be searched flat.
    pub async fn index_coverage(&self, user: &str) -> Result<Option<(usize, usize)>, MemoryError> {
        let Some(t) = self.table(user).await? else {
            return Ok(None);
        };
        Ok(t.index_stats(VECTOR_INDEX)
            .await
            .map_err(|e| self.db_error(user, e))?
            .map(|s| (s.num_indexed_rows, s.num_unindexed_rows)))
    }

    pub async fn count(&self, user: &str) -> Result<usize, MemoryError> {
        match self.table(user).await? {
            Some(t) => t.count_rows(None).await.map_err(|e| self.db_error(user, e)),
            None => Ok(0),
        }
    }

    fn corrupt(&self, user: &str, why: String) -> MemoryError {
        MemoryError::Corrupt {
            user: user.to_string(),
            uri: self.uri.clone(),
            why,
        }
    }

    async fn batches(
        &self,
        user: &str,
        q: impl ExecutableQuery,
    ) -> Result<Vec<RecordBatch>, MemoryError> {
        q.execute()
            .await
            .map_err(|e| self.db_error(user, e))?
            .try_collect()
            .await
            .map_err(|e| self.db_error(user, e))
    }

    /// Runs a query and reads its rows as entries.
    async fn read_rows(
        &self,
        user: &str,
        q: impl ExecutableQuery,
    ) -> Result<Vec<MemoryEntry>, MemoryError> {
        let mut out = Vec::new();
        for b in &self.batches(user, q).await? {
            out.extend(from_batch(b).map_err(|why| self.corrupt(user, why))?);
        }
        Ok(out)
    }

    /// Every column of an entry (all but the vector).
    fn entry_columns(&self, user: &str) -> Vec<String> {
        self.expected_schema(user)
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .filter(|n| n != "vector")
            .collect()
    }

    /// Runs a search that selects only `id` (and `_rowid`).
    async fn nearest_ids(
        &self,
        user: &str,
        q: impl ExecutableQuery,
    ) -> Result<Vec<Hit>, MemoryError> {
        let batches = self.batches(user, q).await?;
        let corrupt = |why: &str| self.corrupt(user, why.to_string());
        let mut out = Vec::new();
        for b in &batches {
            let ids = b
                .column_by_name("id")
                .and_then(|c| c.as_any().downcast_ref::<StringArray>())
                .ok_or_else(|| corrupt("column 'id' is missing or not text"))?;
            let d = b
                .column_by_name("_distance")
                .and_then(|c| c.as_any().downcast_ref::<Float32Array>())
                .ok_or_else(|| corrupt("the search returned no distances"))?;
            let row_ids = b
                .column_by_name("_rowid")
                .and_then(|c| c.as_any().downcast_ref::<UInt64Array>())
                .ok_or_else(|| corrupt("the search returned no row ids"))?;
            out.extend((0..b.num_rows()).map(|i| Hit {
                id: ids.value(i).to_string(),
                row_id: row_ids.value(i),
                distance: d.value(i),
            }));
        }
        Ok(out)
    }

    async fn rows(
        &self,
        user: &str,
        filter: Option<String>,
    ) -> Result<Vec<MemoryEntry>, MemoryError> {
        let Some(t) = self.table(user).await? else {
            return Ok(vec![]);
        };
        let version = t.version().await.map_err(|e| self.db_error(user, e))?;
        // Every column but the vector: an entry does not carry it.
        let mut q = t.query().select(Select::columns(&self.entry_columns(user)));
        if let Some(f) = filter {
            q = q.only_if(f);
        }
        let mut out: Vec<MemoryEntry> = self.read_rows(user, q).await?;
        // What was read is what a later search will want (the screen's memory
        // view reads a passenger's whole memory when a trip starts).
        self.cache_rows(&Self::table_name(user)?, version, &out);
        out.sort_by(|a, b| (a.created_at_ms, &a.id).cmp(&(b.created_at_ms, &b.id)));
        Ok(out)
    }

    /// Every entry of a passenger, oldest first.
    pub async fn entries(&self, user: &str) -> Result<Vec<MemoryEntry>, MemoryError> {
        self.rows(user, None).await
    }

    pub async fn get(&self, user: &str, id: &str) -> Result<Option<MemoryEntry>, MemoryError> {
        let f = format!("id = {}", sql_text(check_id(id)?));
        Ok(self.rows(user, Some(f)).await?.into_iter().next())
    }

    /// Writes what the passenger said after the trip onto its entry.
    /// On an object store with a local queue, a rating the store does not
    /// take waits in the queue like an entry (see `add`).
    pub async fn record_outcome(
        &self,
        user: &str,
        id: &str,
        outcome: &Outcome,
    ) -> Result<Stored, MemoryError> {
        check_id(id)?;
        if let Some(r) = outcome.rating
            && !(1..=5).contains(&r)
        {
            return Err(MemoryError::BadRating(r));
        }
        let writes = || vec![QueuedWrite::outcome(id, outcome)];
        if let Some(queued) = self.upload_before(user, &writes).await? {
            return Ok(queued);
        }
        let r = self.record_outcome_now(user, id, outcome).await;
        self.settle(user, r, &writes)
    }

    async fn record_outcome_now(
        &self,
        user: &str,
        id: &str,
        outcome: &Outcome,
    ) -> Result<(), MemoryError> {
        let t = self
            .table(user)
            .await?
            .ok_or_else(|| MemoryError::NoEntry {
                user: user.to_string(),
                id: id.to_string(),
            })?;
        let update = || {
            let mut u = t
                .update()
                .only_if(format!("id = {}", sql_text(id)))
                .column("takeover", if outcome.takeover { "true" } else { "false" });
            if let Some(r) = outcome.rating {
                u = u.column("rating", r.to_string());
            }
            if let Some(f) = &outcome.feedback {
                u = u.column("feedback", sql_text(f));
            }
            if let Some(m) = &outcome.metrics {
                u = u.column("metrics", sql_text(m));
            }
            u.execute()
        };
        let done = self.retrying(user, update).await?;
        if done.rows_updated == 0 {
            return Err(MemoryError::NoEntry {
                user: user.to_string(),
                id: id.to_string(),
            });
        }
        self.cache_own_write(&Self::table_name(user)?, done.version, |rows| {
            if let Some(e) = rows.get_mut(id) {
                e.takeover = outcome.takeover;
                if let Some(r) = outcome.rating {
                    e.rating = Some(r);
                }
                if let Some(f) = &outcome.feedback {
                    e.feedback = Some(f.clone());
                }
                if let Some(m) = &outcome.metrics {
                    e.metrics = Some(m.clone());
                }
            }
        });
        self.compact_when_due(user, &t, done.version).await;
        Ok(())
    }

    /// The `k` entries whose instructions are most similar to `instruction`,
    /// most similar first, optionally only from one scenario.
    pub async fn retrieve(
        &self,
        user: &str,
        instruction: &str,
        scenario: Option<&str>,
        k: usize,
    ) -> Result<Vec<Retrieved>, MemoryError> {
        if let Some(e) = self.offline() {
            return Err(e);
        }
        let Some(t) = self.table(user).await? else {
            return Ok(vec![]);
        };
        let name = Self::table_name(user)?;
        let version = t.version().await.map_err(|e| self.db_error(user, e))?;
        let query = self.embedder.embed(instruction)?;
        if query.iter().all(|x| *x == 0.0) {
            // Nothing to compare by (no content words): no history, not noise.
            return Ok(vec![]);
        }
        let mut q = t
            .query()
            .nearest_to(query.as_slice())
            .map_err(|e| self.db_error(user, e))?
            .distance_type(DistanceType::Cosine)
            .limit(k.max(1))
            // Probe every IVF partition (LanceDB clamps this to the count): the
            // index is there to keep the vectors in memory, not to approximate.
            .maximum_nprobes(None)
            .and_then(|q| q.minimum_nprobes(PROBE_EVERY_PARTITION))
            .map_err(|e| self.db_error(user, e))?;
        if let Some(s) = scenario {
            q = q.only_if(scenario_filter(s)?);
        }
        let hits = self
            .nearest_ids(user, q.select(Select::columns(&["id"])).with_row_id())
            .await?;
        let ids: Vec<String> = hits.iter().map(|h| h.id.clone()).collect();
        let (mut rows, missing) = self.cached_rows(&name, version, &ids);
        if !missing.is_empty() {
            let row_ids = hits
                .iter()
                .filter(|h| missing.contains(&h.id))
                .map(|h| h.row_id)
                .collect();
            let q = t
                .take_row_ids(row_ids)
                .select(Select::columns(&self.entry_columns(user)));
            let mut fetched: Vec<MemoryEntry> = self.read_rows(user, q).await?;
            // Row ids belong to one table version: should a commit have come
            // between the search and the take, look the rows up by id instead
            // (`rows` caches what it reads).
            if fetched.len() != missing.len() || fetched.iter().any(|e| !missing.contains(&e.id)) {
                let filter = id_filter(missing.iter().map(String::as_str))?;
                fetched = self.rows(user, Some(filter)).await?;
            } else {
                self.cache_rows(&name, version, &fetched);
            }
            rows.extend(fetched.into_iter().map(|e| (e.id.clone(), e)));
        }
        // A row deleted between the search and the fetch is simply not returned.
        let mut out: Vec<Retrieved> = hits
            .into_iter()
            .map(|h| (h.id, h.distance))
            .filter_map(|(id, d)| {
                rows.remove(&id).map(|entry| Retrieved {
                    entry,
                    similarity: 1.0 - d,
                })
            })
            .collect();
        out.sort_by(|a, b| b.similarity.total_cmp(&a.similarity));
        out.truncate(k);
        Ok(out)
    }

    /// Forgets one entry, or the passenger's whole memory. Returns how many rows went.
    pub async fn forget(&self, user: &str, id: Option<&str>) -> Result<usize, MemoryError> {
        let name = Self::table_name(user)?;
        let Some(t) = self.table(user).await? else {
            return Ok(0);
        };
        let before = t
            .count_rows(None)
            .await
            .map_err(|e| self.db_error(user, e))?;
        self.forget_cached_rows(&name);
        match id {
            Some(id) => {
                t.delete(format!("id = {}", sql_text(check_id(id)?)).as_str())
                    .await
                    .map_err(|e| self.db_error(user, e))?;
                let after = t
                    .count_rows(None)
                    .await
                    .map_err(|e| self.db_error(user, e))?;
                Ok(before - after)
            }
            None => {
                self.remember_table(&name, None);
                self.db()
                    .await?
                    .drop_table(&name, &[])
                    .await
                    .map_err(|e| self.db_error(user, e))?;
                // So that the passenger's next trip may create the table anew.
                if let Some(claims) = &self.claims {
                    claims
                        .release(&name)
                        .await
                        .map_err(|e| self.store_error(user, &e))?;
                }
                Ok(before)
            }
        }
    }

    /// Re-embeds a passenger's memory with the embedder in use (after a switch
    /// of embedders). Reads the rows without their vectors, then replaces the
    /// table in one commit.
    pub async fn reembed(&self, user: &str) -> Result<usize, MemoryError> {
        let name = Self::table_name(user)?;
        self.remember_table(&name, None);
        self.forget_cached_rows(&name);
        let t = match self.db().await?.open_table(&name).execute().await {
            Ok(t) => t,
            Err(lancedb::Error::TableNotFound { .. }) => return Ok(0),
            Err(e) => return Err(self.db_error(user, e)),
        };
        let entries: Vec<MemoryEntry> = self.read_rows(user, t.query()).await?;
        let schema = self.expected_schema(user);
        let batch = self.batch(user, &entries)?;
        let reader = RecordBatchIterator::new(vec![Ok(batch)], schema);
        self.db()
            .await?
            .create_table(
                &name,
                Box::new(reader) as Box<dyn arrow_array::RecordBatchReader + Send>,
            )
            .mode(lancedb::database::CreateTableMode::Overwrite)
            .execute()
            .await
            .map_err(|e| self.db_error(user, e))?;
        if let Some(t) = self.table(user).await? {
            self.index_when_large(user, &t).await?;
        }
        Ok(entries.len())
    }
}
