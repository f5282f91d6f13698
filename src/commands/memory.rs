//! `drivetune memory …`: a passenger's memory from the command line.

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};

use drivetune::memory::{
    Embedder, HashEmbedder, MemoryConfigFile, MemoryEntry, MemoryLocation, MemoryStore, Outcome,
    QUEUE_DIR, Stored,
};

use drivetune::domain::ScenarioKind;

#[derive(Debug, Clone, Copy, ValueEnum, Default)]
pub enum EmbedderChoice {
    /// Hashed word and character n-grams: no files needed.
    #[default]
    Builtin,
    /// all-MiniLM-L6-v2 (GGUF, through llama.cpp); `python3 scripts/fetch_models.py minilm` gets it.
    Minilm,
}

/// Where the memory lives and how it is embedded (global flags).
#[derive(Debug, Clone, Args)]
pub struct MemoryArgs {
    /// Memory database: a directory or a fleet's object store, s3://BUCKET/PREFIX (default: the config file's uri, else <data dir>/memory).
    #[arg(long, global = true, value_name = "URI")]
    pub memory: Option<String>,
    /// The fleet store's settings, TOML: uri and [s3] endpoint, region, allow_http (credentials: AWS_* variables or the file). Default: <data dir>/memory.toml when present.
    #[arg(long, global = true, value_name = "FILE")]
    pub memory_config: Option<PathBuf>,
    /// Sentence embedder of the memory.
    #[arg(long, global = true, value_enum, default_value_t = EmbedderChoice::Builtin)]
    pub embedder: EmbedderChoice,
}

impl MemoryArgs {
    /// Where the memory is: `--memory`, else the config file's `uri`, else the data directory.
    pub fn location(&self, data_dir: &Path) -> Result<MemoryLocation> {
        let config = match &self.memory_config {
            Some(path) => Some(
                MemoryConfigFile::read(path)?
                    .with_context(|| format!("memory config {} does not exist", path.display()))?,
            ),
            None => MemoryConfigFile::read(&MemoryConfigFile::default_path(data_dir))?,
        };
        Ok(MemoryLocation::resolve(
            self.memory.as_deref(),
            config.as_ref(),
            &data_dir.join("memory"),
        )?)
    }

    pub fn embedder(&self) -> Result<Arc<dyn Embedder>> {
        Ok(match self.embedder {
            EmbedderChoice::Builtin => Arc::new(HashEmbedder::shipped()?),
            EmbedderChoice::Minilm => Arc::new(drivetune::memory::MiniLmEmbedder::open(
                &drivetune::memory::MiniLmEmbedder::default_path(),
            )?),
        })
    }

    /// Opens the memory; an object store gets the car's local queue in the data directory.
    pub async fn open(&self, data_dir: &Path) -> Result<MemoryStore> {
        let location = self.location(data_dir)?;
        Ok(
            MemoryStore::open_at(&location, self.embedder()?, Some(&data_dir.join(QUEUE_DIR)))
                .await?,
        )
    }
}

#[derive(Subcommand)]
pub enum MemoryCommand {
    /// The passenger's entries, newest first, one line each.
    List {
        #[arg(long)]
        user: String,
        /// At most this many.
        #[arg(long, default_value_t = 20)]
        limit: usize,
    },
    /// Entries in full (all, or the one with ID), as JSON lines with --json.
    Show {
        #[arg(long)]
        user: String,
        id: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// The entries most similar to an instruction (what a decision would be given as history).
    Search {
        #[arg(long)]
        user: String,
        instruction: String,
        #[arg(long)]
        scenario: Option<ScenarioKind>,
        #[arg(long, default_value_t = 3)]
        k: usize,
    },
    /// Rate a trip afterwards: 1-5 and optional words.
    Rate {
        #[arg(long)]
        user: String,
        id: String,
        #[arg(long)]
        rating: Option<u8>,
        #[arg(long)]
        feedback: Option<String>,
        /// The trip ended in a takeover.
        #[arg(long)]
        takeover: bool,
    },
    /// Forget one entry, or (with --all) the passenger's whole memory.
    Forget {
        #[arg(long)]
        user: String,
        id: Option<String>,
        #[arg(long)]
        all: bool,
    },
    /// Every entry as JSON lines (to a file, or standard output).
    Export {
        #[arg(long)]
        user: String,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Entries from JSON lines (as `export` writes them), re-embedded with the embedder in use.
    Import {
        #[arg(long)]
        user: String,
        file: PathBuf,
        /// Commit after every N entries (default: one commit for the whole file).
        #[arg(long)]
        commit_every: Option<usize>,
    },
    /// Re-embed a passenger's memory with the embedder in use (after switching embedders).
    Reembed {
        #[arg(long)]
        user: String,
    },
    /// Every passenger with a memory here, one name a line.
    Passengers,
    /// Upload the writes that wait in this car's local queue (kept while the store was out of reach).
    Sync,
    /// Merge a passenger's small files and remove old table versions (also done on the schedule of assets/memory/store.toml).
    Compact {
        #[arg(long)]
        user: String,
        /// Keep versions younger than this many seconds (default: keep_versions_s of store.toml).
        #[arg(long)]
        keep_versions_s: Option<u64>,
    },
}

fn one_line(e: &MemoryEntry) -> String {
    let rating = e.rating.map_or("-".to_string(), |r| r.to_string());
    format!(
        "{}  {:<12} {:<12} rating {}{}  \"{}\"{}",
        e.id,
        e.scenario.as_deref().unwrap_or("-"),
        e.style.as_deref().unwrap_or("-"),
        rating,
        if e.takeover { " TAKEOVER" } else { "" },
        e.instruction,
        e.feedback
            .as_deref()
            .map_or(String::new(), |f| format!(" -> \"{f}\"")),
    )
}

pub fn run(cmd: MemoryCommand, args: &MemoryArgs, data_dir: &Path) -> Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(run_async(cmd, args, data_dir))
}

async fn run_async(cmd: MemoryCommand, args: &MemoryArgs, data_dir: &Path) -> Result<()> {
    let store = args.open(data_dir).await?;
    let mut out = std::io::stdout().lock();
    match cmd {
        MemoryCommand::List { user, limit } => {
            let entries = store.entries(&user).await?;
            if entries.is_empty() {
                writeln!(out, "{user} has no memory yet ({})", store.uri())?;
            }
            for e in entries.iter().rev().take(limit) {
                writeln!(out, "{}", one_line(e))?;
            }
        }
        MemoryCommand::Show { user, id, json } => {
            let entries = match &id {
                Some(id) => match store.get(&user, id).await? {
                    Some(e) => vec![e],
                    None => bail!("{user} has no entry {id}"),
                },
                None => store.entries(&user).await?,
            };
            for e in &entries {
                if json {
                    writeln!(out, "{}", serde_json::to_string(e)?)?;
                } else {
                    writeln!(out, "{}", serde_json::to_string_pretty(e)?)?;
                }
            }
        }
        MemoryCommand::Search {
            user,
            instruction,
            scenario,
            k,
        } => {
            for r in store
                .retrieve(&user, &instruction, scenario.map(ScenarioKind::name), k)
                .await?
            {
                writeln!(out, "{:.3}  {}", r.similarity, one_line(&r.entry))?;
            }
        }
        MemoryCommand::Rate {
            user,
            id,
            rating,
            feedback,
            takeover,
        } => {
            let stored = store
                .record_outcome(
                    &user,
                    &id,
                    &Outcome {
                        rating,
                        feedback,
                        takeover,
                        metrics: None,
                    },
                )
                .await?;
            writeln!(out, "rated {id}")?;
            if let Stored::Queued { waiting } = stored {
                eprintln!("{}", drivetune::memory::queued_note(waiting));
            }
        }
        MemoryCommand::Forget { user, id, all } => {
            let n = match (id.as_deref(), all) {
                (Some(_), true) => bail!("give an ID or --all, not both"),
                (None, false) => bail!("give the ID of the entry to forget, or --all"),
                (id, _) => store.forget(&user, id).await?,
            };
            writeln!(out, "forgot {n} entr{}", if n == 1 { "y" } else { "ies" })?;
        }
        MemoryCommand::Export { user, out: path } => {
            let text = export_text(&store.entries(&user).await?)?;
            match path {
                Some(p) => std::fs::write(&p, text)
                    .with_context(|| format!("cannot write {}", p.display()))?,
                None => out.write_all(text.as_bytes())?,
            }
        }
        MemoryCommand::Import {
            user,
            file,
            commit_every,
        } => {
            let entries = read_export(&file)?;
            let chunk = commit_every.unwrap_or(entries.len()).max(1);
            let mut done = 0;
            let mut queued = 0;
            for part in entries.chunks(chunk) {
                if let Stored::Queued { .. } = store.add(&user, part).await? {
                    queued += part.len();
                }
                done += part.len();
                eprintln!("imported {done}");
            }
            writeln!(out, "imported {done} entries for {user}")?;
            if queued > 0 {
                eprintln!(
                    "{queued} of them wait in this car's queue: the memory store is out of reach (`drivetune memory sync` uploads them)"
                );
            }
        }
        MemoryCommand::Passengers => {
            for p in store.passengers().await? {
                writeln!(out, "{p}")?;
            }
        }
        MemoryCommand::Sync => {
            let results = store.sync().await?;
            if results.is_empty() {
                writeln!(out, "nothing waits in this car's queue")?;
            }
            let mut failed = 0;
            for (user, r) in results {
                match r {
                    Ok(s) => writeln!(
                        out,
                        "{user}: uploaded {} entries ({} were there already), {} ratings{}",
                        s.added,
                        s.already_there,
                        s.outcomes,
                        if s.rejected > 0 {
                            format!(", dropped {} ratings of unknown entries", s.rejected)
                        } else {
                            String::new()
                        }
                    )?,
                    Err(e) => {
                        failed += 1;
                        writeln!(out, "{user}: {e} ({} still waiting)", store.pending(&user)?)?;
                    }
                }
            }
            if failed > 0 {
                bail!("{failed} passenger(s) could not be uploaded; their writes stay queued");
            }
        }
        MemoryCommand::Compact {
            user,
            keep_versions_s,
        } => {
            let keep = keep_versions_s.unwrap_or(store.settings().keep_versions_s);
            let c = store
                .compact(&user, std::time::Duration::from_secs(keep))
                .await?;
            writeln!(
                out,
                "{user}: merged {} fragments into {}, removed {} old versions ({} bytes)",
                c.fragments_removed, c.fragments_added, c.versions_removed, c.bytes_removed
            )?;
        }
        MemoryCommand::Reembed { user } => {
            let n = store.reembed(&user).await?;
            writeln!(
                out,
                "re-embedded {n} entries with {}",
                store.embedder().name()
            )?;
        }
    }
    Ok(())
}

/// Entries as `memory export` writes them: one JSON object a line.
fn export_text(entries: &[MemoryEntry]) -> Result<String> {
    let mut text = String::new();
    for e in entries {
        text.push_str(&serde_json::to_string(e)?);
        text.push('\n');
    }
    Ok(text)
}

/// Reads and checks a whole export file first: a bad line imports nothing.
fn read_export(file: &Path) -> Result<Vec<MemoryEntry>> {
    let f = std::fs::File::open(file).with_context(|| format!("cannot open {}", file.display()))?;
    let mut entries = Vec::new();
    for (n, line) in std::io::BufReader::new(f).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let e: MemoryEntry = serde_json::from_str(&line)
            .with_context(|| format!("{} line {}", file.display(), n + 1))?;
        entries.push(e);
    }
    Ok(entries)
}
