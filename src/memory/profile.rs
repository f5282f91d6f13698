//! Passenger profiles: who rides, the personality preset their trips start
//! from, and the name that keys their memory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::MemoryError;
use crate::assets::{self, AssetError};
use crate::domain::ScenarioKind;
use crate::policy::{ActionMatrix, Ranges, Style};

/// The longest passenger name (it becomes a table name and a file name).
pub(crate) const MAX_NAME_LEN: usize = 64;

/// Checks a passenger name before it reaches a path or a table: ASCII letters,
/// digits, `-` and `_`, starting with a letter or digit, at most 64 long. So
/// no separators, no `..`, nothing a filesystem or SQL filter would read twice.
pub(crate) fn validate_name(name: &str) -> Result<&str, MemoryError> {
    let bad = |why: &str| MemoryError::BadName {
        name: name.chars().take(80).collect(),
        why: why.to_string(),
    };
    if name.is_empty() {
        return Err(bad("it is empty"));
    }
    if name.len() > MAX_NAME_LEN {
        return Err(bad("it is longer than 64 characters"));
    }
    if !name
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphanumeric())
    {
        return Err(bad("it must start with a letter or digit"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(bad("only letters, digits, '-' and '_' are allowed"));
    }
    Ok(name)
}

/// A personality preset: the style and placement a passenger's trips start from.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Preset {
    pub style: Style,
    pub placement: f64,
}

#[derive(Debug, Clone)]
pub struct Presets(BTreeMap<String, Preset>);

impl Presets {
    pub fn shipped() -> Result<Presets, AssetError> {
        let map: BTreeMap<String, Preset> = assets::parse_toml(assets::PRESETS)?;
        for (name, p) in &map {
            if !(0.0..=1.0).contains(&p.placement) {
                return Err(AssetError::Invalid {
                    path: assets::PRESETS.0.into(),
                    message: format!("preset {name}: placement {} outside 0..1", p.placement),
                });
            }
        }
        Ok(Presets(map))
    }

    pub fn get(&self, name: &str) -> Option<Preset> {
        self.0.get(name).copied()
    }

    pub fn names(&self) -> Vec<&str> {
        self.0.keys().map(String::as_str).collect()
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    display_name: String,
    personality: String,
    #[serde(default = "english")]
    language: String,
    #[serde(default)]
    notes: Option<String>,
}

fn english() -> String {
    "en".into()
}

#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// The validated name that keys the memory.
    pub name: String,
    pub display_name: String,
    pub personality: String,
    pub preset: Preset,
    pub language: String,
    pub notes: Option<String>,
}

/// Profiles that ship inside the binary (`profiles/` in the repository).
const SHIPPED: [(&str, &str); 2] = [
    ("demo", include_str!("../../profiles/demo.toml")),
    ("alex", include_str!("../../profiles/alex.toml")),
];

impl Profile {
    /// The starting matrix this passenger's preset sets.
    pub fn start_matrix(&self, ranges: &Ranges, scenario: Option<ScenarioKind>) -> ActionMatrix {
        ranges.style_matrix(self.preset.style, scenario, self.preset.placement)
    }

    pub fn parse(name: &str, text: &str, presets: &Presets) -> Result<Profile, MemoryError> {
        let name = validate_name(name)?.to_string();
        let bad = |why: String| MemoryError::BadProfile {
            name: name.clone(),
            why,
        };
        let f: ProfileFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let preset = presets.get(&f.personality).ok_or_else(|| {
            bad(format!(
                "personality '{}' is not one of {}",
                f.personality,
                presets.names().join(", ")
            ))
        })?;
        Ok(Profile {
            name: name.clone(),
            display_name: f.display_name,
            personality: f.personality,
            preset,
            language: f.language,
            notes: f.notes,
        })
    }

    /// `<dir>/NAME.toml` when it exists (a passenger's own file wins), else a
    /// shipped profile of that name; otherwise a clear error naming where it
    /// looked.
    pub fn load(name: &str, dir: &Path, presets: &Presets) -> Result<Profile, MemoryError> {
        let name = validate_name(name)?;
        let path: PathBuf = dir.join(format!("{name}.toml"));
        if path.exists() {
            let text = std::fs::read_to_string(&path).map_err(|e| MemoryError::BadProfile {
                name: name.into(),
                why: format!("{}: {e}", path.display()),
            })?;
            return Profile::parse(name, &text, presets);
        }
        match SHIPPED.iter().find(|(n, _)| *n == name) {
            Some((_, text)) => Profile::parse(name, text, presets),
            None => Err(MemoryError::NoProfile {
                name: name.into(),
                path,
                shipped: SHIPPED
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_could_escape_are_refused() {
        for bad in [
            "",
            "..",
            "../bob",
            "a/b",
            "a\\b",
            "bob.toml",
            "-x",
            "a b",
            "é",
            &"x".repeat(65),
        ] {
            assert!(validate_name(bad).is_err(), "{bad:?} accepted");
        }
        for good in ["demo", "alex_2", "Fleet-Rider-7", &"x".repeat(64)] {
            assert!(validate_name(good).is_ok(), "{good:?} refused");
        }
    }

    #[test]
    fn shipped_profiles_load_and_set_their_preset() {
        let presets = Presets::shipped().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let alex = Profile::load("alex", dir.path(), &presets).unwrap();
        assert_eq!(alex.preset.style, Style::Conservative);
        let ranges = Ranges::shipped().unwrap();
        let demo = Profile::load("demo", dir.path(), &presets).unwrap();
        assert!(alex.start_matrix(&ranges, None).kp < demo.start_matrix(&ranges, None).kp);
        // A passenger's own file wins over a shipped one.
        std::fs::write(
            dir.path().join("demo.toml"),
            "display_name = \"Me\"\npersonality = \"aggressive\"\n",
        )
        .unwrap();
        let mine = Profile::load("demo", dir.path(), &presets).unwrap();
        assert_eq!(
            (mine.display_name.as_str(), mine.preset.style),
            ("Me", Style::Aggressive)
        );
    }

    #[test]
    fn missing_or_broken_profiles_are_clear_errors() {
        let presets = Presets::shipped().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let e = Profile::load("nobody", dir.path(), &presets).unwrap_err();
        assert!(
            e.to_string().contains("nobody") && e.to_string().contains("demo"),
            "{e}"
        );
        std::fs::write(
            dir.path().join("x.toml"),
            "display_name = \"X\"\npersonality = \"wild\"\n",
        )
        .unwrap();
        let e = Profile::load("x", dir.path(), &presets).unwrap_err();
        assert!(e.to_string().contains("wild"), "{e}");
    }
}
