//! The car's write-ahead queue for a memory on an object store: what could
//! not reach the store (no network, the store down, a write cut off) is kept
//! here, one JSON line per write, and uploaded when the store answers again.
//!
//! Exactly once: every entry has a unique id, so an upload first asks the
//! store which of the queued ids it already holds and adds only the others; a
//! crash between the store's commit and the queue's truncation therefore
//! repeats nothing. Outcomes (ratings) are plain overwrites and are simply
//! applied again. A file lock keeps two processes of one car from uploading
//! the same queue at once.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::store::{MemoryEntry, Outcome};
use super::{MemoryError, validate_name};

/// One write that waits for the store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub(crate) enum QueuedWrite {
    Add {
        entry: Box<MemoryEntry>,
    },
    Outcome {
        id: String,
        rating: Option<u8>,
        feedback: Option<String>,
        takeover: bool,
        metrics: Option<String>,
    },
}

impl QueuedWrite {
    pub(crate) fn outcome(id: &str, o: &Outcome) -> QueuedWrite {
        QueuedWrite::Outcome {
            id: id.to_string(),
            rating: o.rating,
            feedback: o.feedback.clone(),
            takeover: o.takeover,
            metrics: o.metrics.clone(),
        }
    }
}

/// A directory of per-passenger queue files (`<passenger>.jsonl`).
#[derive(Debug, Clone)]
pub(crate) struct WriteQueue {
    dir: PathBuf,
}

/// Held while a passenger's queue is read and rewritten.
pub(crate) struct QueueLock {
    _file: File,
}

impl WriteQueue {
    pub(crate) fn new(dir: PathBuf) -> WriteQueue {
        WriteQueue { dir }
    }

    fn err(&self, why: impl std::fmt::Display) -> MemoryError {
        MemoryError::Queue {
            dir: self.dir.clone(),
            why: why.to_string(),
        }
    }

    fn file(&self, user: &str) -> Result<PathBuf, MemoryError> {
        Ok(self.dir.join(format!("{}.jsonl", validate_name(user)?)))
    }

    /// Locks a passenger's queue against other processes of this car.
    pub(crate) fn lock(&self, user: &str) -> Result<QueueLock, MemoryError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| self.err(e))?;
        let path = self.dir.join(format!("{}.lock", validate_name(user)?));
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| self.err(e))?;
        file.lock().map_err(|e| self.err(e))?;
        Ok(QueueLock { _file: file })
    }

    /// Appends writes (synced to disk before returning); how many now wait.
    pub(crate) fn push(
        &self,
        _held: &QueueLock,
        user: &str,
        writes: &[QueuedWrite],
    ) -> Result<usize, MemoryError> {
        let path = self.file(user)?;
        let mut text = String::new();
        for w in writes {
            text.push_str(&serde_json::to_string(w).map_err(|e| self.err(e))?);
            text.push('\n');
        }
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| self.err(e))?;
        f.write_all(text.as_bytes()).map_err(|e| self.err(e))?;
        f.sync_all().map_err(|e| self.err(e))?;
        Ok(self.pending(user)?.len())
    }

    /// The writes that wait, oldest first. A last line cut off by a crash
    /// mid-write is skipped (its write never returned, so nobody was told it
    /// was kept); a bad line elsewhere is an error, never silently dropped.
    pub(crate) fn pending(&self, user: &str) -> Result<Vec<QueuedWrite>, MemoryError> {
        let path = self.file(user)?;
        let f = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
            Err(e) => return Err(self.err(e)),
        };
        let lines: Vec<String> = BufReader::new(f)
            .lines()
            .collect::<Result<_, _>>()
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        let last = lines.len().saturating_sub(1);
        for (i, line) in lines.iter().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match serde_json::from_str(line) {
                Ok(w) => out.push(w),
                Err(e) if i == last => {
                    tracing::warn!("{}: skipping a torn last line: {e}", path.display());
                }
                Err(e) => {
                    return Err(self.err(format!("{} line {}: {e}", path.display(), i + 1)));
                }
            }
        }
        Ok(out)
    }

    /// Passengers with writes waiting.
    pub(crate) fn users(&self) -> Result<Vec<String>, MemoryError> {
        let rd = match std::fs::read_dir(&self.dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
            Err(e) => return Err(self.err(e)),
        };
        let mut users = Vec::new();
        for e in rd {
            let e = e.map_err(|e| self.err(e))?;
            let name = e.file_name().to_string_lossy().to_string();
            if let Some(u) = name.strip_suffix(".jsonl")
                && validate_name(u).is_ok()
                && e.metadata().map(|m| m.len() > 0).unwrap_or(false)
            {
                users.push(u.to_string());
            }
        }
        users.sort();
        Ok(users)
    }

    /// Drops the first `done` writes (uploaded), keeping any that came after.
    pub(crate) fn drop_first(
        &self,
        _held: &QueueLock,
        user: &str,
        done: usize,
    ) -> Result<(), MemoryError> {
        let path = self.file(user)?;
        let rest: Vec<QueuedWrite> = self.pending(user)?.into_iter().skip(done).collect();
        let tmp = path.with_extension("jsonl.tmp");
        let mut text = String::new();
        for w in &rest {
            text.push_str(&serde_json::to_string(w).map_err(|e| self.err(e))?);
            text.push('\n');
        }
        let mut f = File::create(&tmp).map_err(|e| self.err(e))?;
        f.write_all(text.as_bytes()).map_err(|e| self.err(e))?;
        f.sync_all().map_err(|e| self.err(e))?;
        // Rename is atomic: a crash leaves either the old queue or the new one.
        std::fs::rename(&tmp, &path).map_err(|e| self.err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::ActionMatrix;

    fn entry(text: &str) -> MemoryEntry {
        MemoryEntry::new(
            text,
            "clear",
            ActionMatrix {
                kp: 1.0,
                ki: 0.1,
                kd: 0.1,
                w_lat: 1.0,
                w_heading: 0.5,
                w_steer: 0.3,
            },
            "why",
        )
    }

    #[test]
    fn writes_survive_in_order_and_drop_only_what_was_uploaded() {
        let dir = tempfile::tempdir().expect("tmp");
        let q = WriteQueue::new(dir.path().join("q"));
        let lock = q.lock("ana").expect("lock");
        let a = entry("slow down");
        let b = entry("hurry up");
        let o = QueuedWrite::outcome(
            &a.id,
            &Outcome {
                rating: Some(4),
                ..Default::default()
            },
        );
        q.push(
            &lock,
            "ana",
            &[QueuedWrite::Add {
                entry: Box::new(a.clone()),
            }],
        )
        .expect("push");
        let waiting = q
            .push(
                &lock,
                "ana",
                &[
                    QueuedWrite::Add {
                        entry: Box::new(b.clone()),
                    },
                    o.clone(),
                ],
            )
            .expect("push");
        assert_eq!(waiting, 3);
        assert_eq!(q.users().expect("users"), vec!["ana".to_string()]);
        q.drop_first(&lock, "ana", 1).expect("drop");
        assert_eq!(
            q.pending("ana").expect("pending"),
            vec![QueuedWrite::Add { entry: Box::new(b) }, o]
        );
        q.drop_first(&lock, "ana", 2).expect("drop");
        assert!(q.pending("ana").expect("pending").is_empty());
        assert!(q.users().expect("users").is_empty());
    }

    #[test]
    fn a_torn_last_line_is_skipped_and_a_bad_middle_line_is_an_error() {
        let dir = tempfile::tempdir().expect("tmp");
        let q = WriteQueue::new(dir.path().to_path_buf());
        let lock = q.lock("ana").expect("lock");
        q.push(
            &lock,
            "ana",
            &[QueuedWrite::Add {
                entry: Box::new(entry("a")),
            }],
        )
        .expect("push");
        let path = dir.path().join("ana.jsonl");
        let mut f = OpenOptions::new().append(true).open(&path).expect("open");
        f.write_all(b"{\"op\":\"add\",\"entr").expect("write");
        assert_eq!(q.pending("ana").expect("torn tail").len(), 1);
        f.write_all(b"\n{\"op\":\"add\"}\n").expect("write");
        assert!(q.pending("ana").is_err());
    }

    #[test]
    fn a_name_cannot_leave_the_queue_directory() {
        let dir = tempfile::tempdir().expect("tmp");
        let q = WriteQueue::new(dir.path().to_path_buf());
        for bad in ["../x", "/etc/passwd", "a%2fb", "..", "a/b"] {
            assert!(q.lock(bad).is_err(), "{bad}");
            assert!(q.pending(bad).is_err(), "{bad}");
        }
    }
}
