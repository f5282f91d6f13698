//! Where a memory lives: a directory on the car, or a prefix on an
//! S3-compatible object store shared by the fleet (AWS, MinIO, SeaweedFS).
//!
//! The object-store settings come from a small TOML file (`memory.toml` in the
//! data directory, or `--memory-config`) and from the usual `AWS_*`
//! environment variables, which LanceDB reads itself; the file wins where both
//! say something. Secrets never leave this type in clear: `Debug` masks them
//! and every error text passes through [`MemoryLocation::redact`].

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::MemoryError;

/// A memory database's address and how to reach it.
#[derive(Clone, PartialEq)]
pub struct MemoryLocation {
    uri: String,
    /// LanceDB storage options (`aws_endpoint`, `aws_region`, …).
    options: BTreeMap<String, String>,
    /// Values that must never be shown (keys and tokens).
    secrets: Vec<String>,
}

/// `memory.toml`: a fleet's object store.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemoryConfigFile {
    /// `s3://BUCKET/PREFIX`, or a directory.
    pub uri: Option<String>,
    #[serde(default)]
    pub s3: S3Config,
}

/// The S3 client's settings; each falls back to its `AWS_*` variable.
#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct S3Config {
    /// e.g. `http://127.0.0.1:8333` for a store on the car's own network.
    pub endpoint: Option<String>,
    pub region: Option<String>,
    /// Plain HTTP is refused unless this is set (a local store, never the internet).
    pub allow_http: Option<bool>,
    pub access_key_id: Option<String>,
    pub secret_access_key: Option<String>,
    pub session_token: Option<String>,
    /// Path-style requests (`endpoint/bucket/key`), which most self-hosted stores want.
    pub virtual_hosted_style: Option<bool>,
}

impl fmt::Debug for S3Config {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let masked = |s: &Option<String>| s.as_ref().map(|_| "***");
        f.debug_struct("S3Config")
            .field("endpoint", &self.endpoint)
            .field("region", &self.region)
            .field("allow_http", &self.allow_http)
            .field("access_key_id", &masked(&self.access_key_id))
            .field("secret_access_key", &masked(&self.secret_access_key))
            .field("session_token", &masked(&self.session_token))
            .field("virtual_hosted_style", &self.virtual_hosted_style)
            .finish()
    }
}

impl fmt::Debug for MemoryLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let options: BTreeMap<&str, &str> = self
            .options
            .iter()
            .map(|(k, v)| {
                let shown = if self.secrets.contains(v) { "***" } else { v };
                (k.as_str(), shown)
            })
            .collect();
        f.debug_struct("MemoryLocation")
            .field("uri", &self.uri)
            .field("options", &options)
            .finish()
    }
}

/// Environment variables whose values are secrets (masked wherever they could show).
const SECRET_ENV: [&str; 3] = [
    "AWS_SECRET_ACCESS_KEY",
    "AWS_SESSION_TOKEN",
    "AWS_ACCESS_KEY_ID",
];

impl MemoryLocation {
    /// A directory on this machine.
    pub fn local(dir: &Path) -> MemoryLocation {
        MemoryLocation {
            uri: dir.display().to_string(),
            options: BTreeMap::new(),
            secrets: vec![],
        }
    }

    /// From `--memory` (which wins) and the config file, else `default_dir`.
    pub fn resolve(
        flag: Option<&str>,
        config: Option<&MemoryConfigFile>,
        default_dir: &Path,
    ) -> Result<MemoryLocation, MemoryError> {
        let uri = flag
            .map(str::to_string)
            .or_else(|| config.and_then(|c| c.uri.clone()));
        let Some(uri) = uri else {
            return Ok(MemoryLocation::local(default_dir));
        };
        let s3 = config.map(|c| &c.s3);
        MemoryLocation::parse(&uri, s3)
    }

    /// Checks a URI (and the S3 settings, for `s3://`).
    pub fn parse(uri: &str, s3: Option<&S3Config>) -> Result<MemoryLocation, MemoryError> {
        let bad = |why: String| MemoryError::BadLocation {
            uri: uri.chars().take(200).collect(),
            why,
        };
        let Some((scheme, rest)) = uri.split_once("://") else {
            if uri.trim().is_empty() {
                return Err(bad("it is empty".into()));
            }
            return Ok(MemoryLocation::local(Path::new(uri)));
        };
        match scheme {
            "file" => return Ok(MemoryLocation::local(Path::new(rest))),
            "s3" => {}
            other => {
                return Err(bad(format!(
                    "scheme '{other}' is not supported (a directory, file://DIR or s3://BUCKET/PREFIX)"
                )));
            }
        }
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        check_bucket(bucket).map_err(|w| bad(w.to_string()))?;
        if prefix.split('/').any(|p| p == ".." || p == ".") {
            return Err(bad("the prefix may not contain '.' or '..'".into()));
        }
        let mut options = BTreeMap::new();
        let mut secrets: Vec<String> = SECRET_ENV
            .iter()
            .filter_map(|k| std::env::var(k).ok())
            .filter(|v| !v.is_empty())
            .collect();
        let empty = S3Config::default();
        let s3 = s3.unwrap_or(&empty);
        let endpoint = s3.endpoint.clone().or_else(|| {
            std::env::var("AWS_ENDPOINT_URL")
                .or_else(|_| std::env::var("AWS_ENDPOINT"))
                .ok()
        });
        let allow_http = s3.allow_http.unwrap_or_else(|| {
            std::env::var("AWS_ALLOW_HTTP").is_ok_and(|v| matches!(v.as_str(), "1" | "true"))
        });
        if let Some(e) = &endpoint {
            if e.starts_with("http://") && !allow_http {
                return Err(bad(format!(
                    "endpoint {e} is plain HTTP; set allow_http = true (or AWS_ALLOW_HTTP=true) for a store on a local network"
                )));
            }
            if !(e.starts_with("http://") || e.starts_with("https://")) {
                return Err(bad(format!("endpoint '{e}' is not an http(s) URL")));
            }
            options.insert("aws_endpoint".into(), e.clone());
            // Self-hosted stores serve buckets under the path, not as hosts.
            let virtual_hosted = s3.virtual_hosted_style.unwrap_or(false);
            options.insert(
                "aws_virtual_hosted_style_request".into(),
                virtual_hosted.to_string(),
            );
        }
        if allow_http {
            options.insert("allow_http".into(), "true".into());
        }
        if let Some(r) = &s3.region {
            options.insert("aws_region".into(), r.clone());
        }
        for (key, value) in [
            ("aws_access_key_id", &s3.access_key_id),
            ("aws_secret_access_key", &s3.secret_access_key),
            ("aws_session_token", &s3.session_token),
        ] {
            if let Some(v) = value {
                options.insert(key.into(), v.clone());
                secrets.push(v.clone());
            }
        }
        secrets.sort();
        secrets.dedup();
        Ok(MemoryLocation {
            uri: uri.trim_end_matches('/').to_string(),
            options,
            secrets,
        })
    }

    pub fn uri(&self) -> &str {
        &self.uri
    }

    /// A directory on this machine, not an object store.
    pub fn is_local(&self) -> bool {
        !self.uri.contains("://")
    }

    /// Bucket and key prefix of an `s3://` location.
    pub(crate) fn bucket_and_prefix(&self) -> Option<(&str, &str)> {
        let rest = self.uri.strip_prefix("s3://")?;
        Some(rest.split_once('/').unwrap_or((rest, "")))
    }

    pub(crate) fn storage_options(&self) -> impl Iterator<Item = (&String, &String)> {
        self.options.iter()
    }

    /// Masks every secret this location knows in `text`.
    pub fn redact(&self, text: &str) -> String {
        let mut out = text.to_string();
        for s in &self.secrets {
            if s.len() >= 4 {
                out = out.replace(s.as_str(), "***");
            }
        }
        out
    }

    /// A directory name for this location's local queue (one per store, so
    /// two fleets never mix their waiting writes).
    pub(crate) fn queue_key(&self) -> String {
        use sha2::{Digest, Sha256};
        let digest = Sha256::digest(self.uri.as_bytes());
        digest.iter().take(8).map(|b| format!("{b:02x}")).collect()
    }
}

impl MemoryConfigFile {
    /// Reads `path`; `Ok(None)` when there is no such file.
    pub fn read(path: &Path) -> Result<Option<MemoryConfigFile>, MemoryError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(MemoryError::BadConfig {
                    path: path.to_path_buf(),
                    why: e.to_string(),
                });
            }
        };
        toml::from_str(&text)
            .map(Some)
            .map_err(|e| MemoryError::BadConfig {
                path: path.to_path_buf(),
                // toml quotes the offending line; keep only its message.
                why: e.message().to_string(),
            })
    }

    /// `memory.toml` in the data directory.
    pub fn default_path(data_dir: &Path) -> PathBuf {
        data_dir.join("memory.toml")
    }
}

/// S3's bucket naming rules (3-63 lowercase letters, digits, '.' and '-').
fn check_bucket(b: &str) -> Result<(), &'static str> {
    if b.len() < 3 || b.len() > 63 {
        return Err("a bucket name has 3 to 63 characters");
    }
    if !b
        .chars()
        .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '.' || c == '-')
    {
        return Err("a bucket name has only lowercase letters, digits, '.' and '-'");
    }
    if !b.starts_with(|c: char| c.is_ascii_alphanumeric())
        || !b.ends_with(|c: char| c.is_ascii_alphanumeric())
    {
        return Err("a bucket name starts and ends with a letter or digit");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s3(endpoint: &str, allow_http: bool) -> S3Config {
        S3Config {
            endpoint: Some(endpoint.into()),
            allow_http: Some(allow_http),
            access_key_id: Some("AKIDEXAMPLE".into()),
            secret_access_key: Some("wJalrXUtnFEMI-secret".into()),
            ..Default::default()
        }
    }

    #[test]
    fn a_path_is_local_and_s3_is_not() {
        let l = MemoryLocation::parse("/tmp/mem", None).expect("path");
        assert!(l.is_local());
        let r = MemoryLocation::parse(
            "s3://fleet/mem/",
            Some(&s3("https://store.example:9000", false)),
        )
        .expect("s3");
        assert!(!r.is_local());
        assert_eq!(r.uri(), "s3://fleet/mem");
        let opts: BTreeMap<_, _> = r.storage_options().collect();
        assert_eq!(
            opts.get(&"aws_endpoint".to_string()).map(|s| s.as_str()),
            Some("https://store.example:9000")
        );
    }

    #[test]
    fn plain_http_only_when_asked() {
        let e = MemoryLocation::parse("s3://fleet/mem", Some(&s3("http://10.0.0.2:8333", false)))
            .expect_err("http refused");
        assert!(e.to_string().contains("allow_http"), "{e}");
        MemoryLocation::parse("s3://fleet/mem", Some(&s3("http://10.0.0.2:8333", true)))
            .expect("http allowed");
    }

    #[test]
    fn bad_buckets_and_schemes_are_refused() {
        for uri in [
            "s3://Fleet/mem",
            "s3://ab/mem",
            "s3://fleet_x/mem",
            "s3://-fleet/mem",
            "s3://fleet/../other",
            "gs://fleet/mem",
            "",
        ] {
            assert!(MemoryLocation::parse(uri, None).is_err(), "{uri}");
        }
    }

    #[test]
    fn secrets_are_masked_in_debug_and_errors() {
        let l = MemoryLocation::parse("s3://fleet/mem", Some(&s3("https://s.example", false)))
            .expect("s3");
        let shown = format!("{l:?}");
        assert!(!shown.contains("wJalrXUtnFEMI-secret"), "{shown}");
        assert!(!shown.contains("AKIDEXAMPLE"), "{shown}");
        assert_eq!(
            l.redact("denied for AKIDEXAMPLE / wJalrXUtnFEMI-secret"),
            "denied for *** / ***"
        );
        let cfg = format!("{:?}", s3("https://s.example", false));
        assert!(!cfg.contains("wJalrXUtnFEMI-secret"), "{cfg}");
    }

    #[test]
    fn the_flag_wins_over_the_file() {
        let file = MemoryConfigFile {
            uri: Some("s3://fleet/a".into()),
            s3: s3("https://s.example", false),
        };
        let dir = Path::new("/tmp/x");
        let l = MemoryLocation::resolve(Some("s3://fleet/b"), Some(&file), dir).expect("flag");
        assert_eq!(l.uri(), "s3://fleet/b");
        let l = MemoryLocation::resolve(None, Some(&file), dir).expect("file");
        assert_eq!(l.uri(), "s3://fleet/a");
        let l = MemoryLocation::resolve(None, None, dir).expect("default");
        assert!(l.is_local());
    }
}
