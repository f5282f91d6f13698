//! One creator per passenger table on an object store.
//!
//! Why: LanceDB's `create_table` commits its first version as an Overwrite,
//! and Lance rebases an Overwrite over any concurrent commit instead of
//! failing. Two cars creating the same passenger's table at once therefore
//! did not conflict: the later creation landed as a new version on top of
//! the other car's trips and wiped them (measured on SeaweedFS: four cars
//! appending 100 trips each from an empty store kept 327 of 400 rows; the
//! log shows `read_version=0 committed_version=71 operation="Overwrite"`).
//! Appends among themselves are safe (the store's conditional PUT makes a
//! losing commit retry), so only the creation needs a guard: a claim object
//! written with `If-None-Match: *`, which exactly one car can create. The
//! others wait for the table to appear and append to it.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use object_store::aws::{AmazonS3, AmazonS3Builder, AmazonS3ConfigKey};
use object_store::path::Path as StorePath;
use object_store::{ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload, RetryConfig};

use super::location::MemoryLocation;

/// The claims of one memory location (`<prefix>/_drivetune_claims/<table>`).
pub(crate) struct Claims {
    store: Arc<AmazonS3>,
    dir: StorePath,
}

/// What a claim attempt found.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Claim {
    /// This car creates the table.
    Won,
    /// Another car claimed it (and is creating it, or has).
    Taken,
}

impl Claims {
    /// The claims of an `s3://` location; `None` for a local directory.
    pub(crate) fn of(
        location: &MemoryLocation,
        retries: usize,
        retry_timeout: Duration,
    ) -> Result<Option<Claims>, String> {
        let Some((bucket, prefix)) = location.bucket_and_prefix() else {
            return Ok(None);
        };
        // The same settings LanceDB gets: the AWS_* variables, then the config file's.
        let mut b = AmazonS3Builder::from_env().with_bucket_name(bucket);
        for (k, v) in location.storage_options() {
            if k == "allow_http" {
                b = b.with_allow_http(v == "true");
            } else if let Ok(key) = k.parse::<AmazonS3ConfigKey>() {
                b = b.with_config(key, v.clone());
            }
        }
        let retry = RetryConfig {
            max_retries: retries,
            retry_timeout,
            ..Default::default()
        };
        let store = b
            .with_retry(retry)
            .build()
            .map_err(|e| location.redact(&e.to_string()))?;
        let dir = if prefix.is_empty() {
            StorePath::from("_drivetune_claims")
        } else {
            StorePath::from(format!("{prefix}/_drivetune_claims"))
        };
        Ok(Some(Claims {
            store: Arc::new(store),
            dir,
        }))
    }

    fn path(&self, table: &str) -> StorePath {
        self.dir.clone().join(table)
    }

    /// Claims the creation of `table`. A claim older than `stale` whose
    /// table never appeared (its car died before creating it) is taken over.
    pub(crate) async fn claim(
        &self,
        table: &str,
        stale: Duration,
    ) -> Result<Claim, object_store::Error> {
        let path = self.path(table);
        for _ in 0..2 {
            let stamp = format!(
                "pid {} at {:?}\n",
                std::process::id(),
                SystemTime::now()
                    .duration_since(SystemTime::UNIX_EPOCH)
                    .unwrap_or_default()
            );
            let put = self
                .store
                .put_opts(
                    &path,
                    PutPayload::from(stamp.into_bytes()),
                    PutOptions {
                        mode: PutMode::Create,
                        ..Default::default()
                    },
                )
                .await;
            match put {
                Ok(_) => return Ok(Claim::Won),
                Err(object_store::Error::AlreadyExists { .. }) => {
                    let meta = self.store.head(&path).await?;
                    let now_ms = SystemTime::now()
                        .duration_since(SystemTime::UNIX_EPOCH)
                        .unwrap_or_default()
                        .as_millis() as i64;
                    let age_ms = now_ms - meta.last_modified.timestamp_millis();
                    if age_ms < stale.as_millis() as i64 {
                        return Ok(Claim::Taken);
                    }
                    tracing::warn!("memory: taking over a stale creation claim on {table}");
                    self.store.delete(&path).await?;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(Claim::Taken)
    }

    /// Removes the claim (after the table is dropped, so it can be created again).
    pub(crate) async fn release(&self, table: &str) -> Result<(), object_store::Error> {
        match self.store.delete(&self.path(table)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(e),
        }
    }
}
