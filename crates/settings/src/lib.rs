//! Layered settings for NIRF's binaries, in the order the house style gives: a component's
//! defaults, then a TOML file, then `NIRF__SECTION__KEY` environment variables, then
//! command-line flags. The result is deserialised into the component's serde struct, so an
//! unknown key or a value of the wrong type is an error that names where it came from.
//!
//! # Layout
//! - [`Layers`]: which file sections and environment sections land where in the struct;
//!   [`Layers::load`] applies them in order.
//! - [`SettingsError`]: what was wrong, with the file, variable or flag that said it.
//!
//! A section maps to a path inside the struct: the ingest service reads `[ingest]` into its
//! top level and `[store]` and `[objects]` into its `store` and `objects` fields, and so
//! `NIRF__STORE__DATABASE_URL` sets `store.database_url`. An environment value is read as the
//! type the default has there: as text for text (and for unset options), as JSON otherwise
//! (`8`, `true`, `[1, 2]`).

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};

/// Why settings could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    /// The settings file could not be read.
    #[error("reading the settings file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The settings file is not valid TOML.
    #[error("the settings file {path} is not valid TOML: {message}")]
    Toml {
        /// The file.
        path: String,
        /// The parser's message, with the line.
        message: String,
    },
    /// A value does not fit the setting it names.
    #[error("{origin}: {message}")]
    Invalid {
        /// Where it came from: the file and key, the variable, or the flag.
        origin: String,
        /// What was wrong (expected vs got).
        message: String,
    },
}

/// Where each settings section goes inside a component's struct.
#[derive(Debug, Clone)]
pub struct Layers {
    sections: Vec<(String, Vec<String>)>,
}

/// One override from a command-line flag: the dotted path in the struct and its value.
#[derive(Debug, Clone, PartialEq)]
pub struct FlagValue {
    /// The flag as the user typed it, for errors (`--listen`).
    pub flag: String,
    /// Dotted path inside the struct (`listen`, `store.database_url`).
    pub path: String,
    /// The value.
    pub value: Value,
}

impl FlagValue {
    /// An override of `path` by `flag` with `value`.
    pub fn new(flag: &str, path: &str, value: impl Into<Value>) -> Self {
        Self {
            flag: flag.into(),
            path: path.into(),
            value: value.into(),
        }
    }
}

impl Layers {
    /// Settings whose sections are given as `(section, path)`: `("ingest", "")` puts
    /// `[ingest]` at the top level, `("store", "store")` puts `[store]` in the `store` field.
    pub fn new(sections: &[(&str, &str)]) -> Self {
        Self {
            sections: sections
                .iter()
                .map(|(s, p)| {
                    (
                        s.to_ascii_lowercase(),
                        p.split('.')
                            .filter(|x| !x.is_empty())
                            .map(str::to_owned)
                            .collect(),
                    )
                })
                .collect(),
        }
    }

    /// Loads `T`: its defaults, then `file` (when given), then the `NIRF__` variables among
    /// `env`, then `flags`.
    pub fn load<T>(
        &self,
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
        flags: &[FlagValue],
    ) -> Result<T, SettingsError>
    where
        T: Serialize + DeserializeOwned + Default,
    {
        let mut value = serde_json::to_value(T::default()).map_err(|e| SettingsError::Invalid {
            origin: "defaults".into(),
            message: e.to_string(),
        })?;
        // Which layer last set each path, so that a value the struct refuses is blamed on
        // the file key, variable or flag that gave it.
        let mut origins: Vec<(Vec<String>, String)> = Vec::new();
        if let Some(path) = file {
            let shown = path.display().to_string();
            let text = std::fs::read_to_string(path).map_err(|source| SettingsError::Read {
                path: shown.clone(),
                source,
            })?;
            self.apply_file(&mut value, &text, &shown, &mut origins)?;
        }
        let mut vars: Vec<(String, String)> = env
            .into_iter()
            .filter(|(k, _)| k.starts_with("NIRF__"))
            .collect();
        vars.sort();
        for (name, raw) in vars {
            let path = self.apply_env(&mut value, &name, &raw)?;
            origins.extend(path.map(|p| (p, name.clone())));
        }
        for f in flags {
            let path: Vec<String> = f.path.split('.').map(str::to_owned).collect();
            set_path(&mut value, &path, f.value.clone()).map_err(|message| {
                SettingsError::Invalid {
                    origin: f.flag.clone(),
                    message,
                }
            })?;
            origins.push((path, f.flag.clone()));
        }
        serde_path_to_error::deserialize(value).map_err(|e| {
            let at = e.path().to_string();
            SettingsError::Invalid {
                origin: origin_of(&origins, &at),
                message: format!("{at}: {}", e.inner()),
            }
        })
    }

    fn section_path(&self, section: &str) -> Option<&[String]> {
        self.sections
            .iter()
            .find(|(s, _)| s == section)
            .map(|(_, p)| p.as_slice())
    }

    fn apply_file(
        &self,
        value: &mut Value,
        text: &str,
        shown: &str,
        origins: &mut Vec<(Vec<String>, String)>,
    ) -> Result<(), SettingsError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| SettingsError::Toml {
            path: shown.into(),
            message: e.to_string(),
        })?;
        for (section, body) in table {
            let Some(path) = self.section_path(&section.to_ascii_lowercase()) else {
                // Sections of other components share the file.
                continue;
            };
            let toml::Value::Table(body) = body else {
                return Err(SettingsError::Invalid {
                    origin: format!("{shown}: {section}"),
                    message: "expected a [section] table".into(),
                });
            };
            for (key, v) in body {
                let json = serde_json::to_value(&v).map_err(|e| SettingsError::Invalid {
                    origin: format!("{shown}: [{section}] {key}"),
                    message: e.to_string(),
                })?;
                let mut full = path.to_vec();
                full.push(key.clone());
                let origin = format!("{shown}: [{section}] {key}");
                set_path(value, &full, json).map_err(|message| SettingsError::Invalid {
                    origin: origin.clone(),
                    message,
                })?;
                origins.push((full, origin));
            }
        }
        Ok(())
    }

    /// Applies one `NIRF__` variable; the path it set, or `None` for another component's.
    fn apply_env(
        &self,
        value: &mut Value,
        name: &str,
        raw: &str,
    ) -> Result<Option<Vec<String>>, SettingsError> {
        let rest = &name["NIRF__".len()..];
        let mut parts = rest.split("__").map(str::to_ascii_lowercase);
        let Some(section) = parts.next() else {
            return Ok(None);
        };
        let Some(path) = self.section_path(&section) else {
            return Ok(None);
        };
        let keys: Vec<String> = parts.collect();
        if keys.is_empty() || keys.iter().any(String::is_empty) {
            return Err(SettingsError::Invalid {
                origin: name.into(),
                message: "expected NIRF__SECTION__KEY".into(),
            });
        }
        let mut full = path.to_vec();
        full.extend(keys);
        let typed = match get_path(value, &full) {
            None | Some(Value::Null) => {
                serde_json::from_str::<Value>(raw).unwrap_or_else(|_| Value::String(raw.into()))
            }
            Some(Value::String(_)) => Value::String(raw.into()),
            Some(other) => {
                serde_json::from_str::<Value>(raw).map_err(|_| SettingsError::Invalid {
                    origin: name.into(),
                    message: format!(
                        "{raw:?} is not a value of the setting's type (its default is {other})"
                    ),
                })?
            }
        };
        set_path(value, &full, typed).map_err(|message| SettingsError::Invalid {
            origin: name.into(),
            message,
        })?;
        Ok(Some(full))
    }
}

/// The layer that last set the setting at `at` (a path as serde names it, `train.iters` or
/// `stages[1]`), or the defaults.
fn origin_of(origins: &[(Vec<String>, String)], at: &str) -> String {
    let segments: Vec<&str> = at
        .split('.')
        .map(|s| s.split('[').next().unwrap_or(s))
        .collect();
    origins
        .iter()
        .rev()
        .find(|(path, _)| {
            path.len() <= segments.len() && path.iter().zip(&segments).all(|(a, b)| a == b)
        })
        .map(|(_, origin)| origin.clone())
        .unwrap_or_else(|| "the defaults".into())
}

fn get_path<'a>(value: &'a Value, path: &[String]) -> Option<&'a Value> {
    path.iter().try_fold(value, |v, k| v.get(k))
}

fn set_path(value: &mut Value, path: &[String], new: Value) -> Result<(), String> {
    let Some((last, parents)) = path.split_last() else {
        return Err("empty setting name".into());
    };
    let mut cur = value;
    for k in parents {
        if cur.get(k).is_none_or(Value::is_null)
            && let Value::Object(m) = cur
        {
            m.insert(k.clone(), Value::Object(Map::new()));
        }
        cur = match cur {
            Value::Object(m) => m.get_mut(k).ok_or_else(|| format!("no setting {k} here"))?,
            _ => return Err(format!("{k} is not a section")),
        };
    }
    match cur {
        Value::Object(m) => {
            m.insert(last.clone(), new);
            Ok(())
        }
        _ => Err(format!("{last}: its parent is not a section")),
    }
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    use super::*;

    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Store {
        database_url: String,
        max_connections: u32,
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Service {
        listen: String,
        limit: u64,
        cert: Option<String>,
        store: Store,
    }

    impl Default for Service {
        fn default() -> Self {
            Self {
                listen: "0.0.0.0:1".into(),
                limit: 10,
                cert: None,
                store: Store {
                    database_url: "sqlite://a.db".into(),
                    max_connections: 4,
                },
            }
        }
    }

    fn layers() -> Layers {
        Layers::new(&[("service", ""), ("store", "store")])
    }

    fn env(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect()
    }

    #[test]
    fn file_then_env_then_flags_each_override_the_one_before() {
        let dir = std::env::temp_dir().join(format!("nirf-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("nirf.toml");
        std::fs::write(
            &file,
            "[service]\nlisten = \"127.0.0.1:5\"\nlimit = 20\n[store]\nmax_connections = 9\n\
             [worker]\nanything = 1\n",
        )
        .expect("write");
        let got: Service = layers()
            .load(
                Some(&file),
                env(&[
                    ("NIRF__SERVICE__LIMIT", "30"),
                    ("NIRF__STORE__DATABASE_URL", "postgres://h/db"),
                    ("NIRF__SERVICE__CERT", "/etc/cert.pem"),
                    ("NIRF__OTHER__X", "ignored"),
                    ("PATH", "/bin"),
                ]),
                &[FlagValue::new("--limit", "limit", 40)],
            )
            .expect("load");
        assert_eq!(got.listen, "127.0.0.1:5", "from the file");
        assert_eq!(got.limit, 40, "the flag wins over env and file");
        assert_eq!(got.cert.as_deref(), Some("/etc/cert.pem"));
        assert_eq!(got.store.database_url, "postgres://h/db");
        assert_eq!(got.store.max_connections, 9);
        let defaults: Service = layers().load(None, env(&[]), &[]).expect("defaults");
        assert_eq!(defaults, Service::default());
        std::fs::remove_dir_all(&dir).expect("clean");
    }

    #[test]
    fn bad_values_name_their_origin() {
        let err = layers()
            .load::<Service>(None, env(&[("NIRF__SERVICE__LIMIT", "many")]), &[])
            .expect_err("not a number");
        let text = err.to_string();
        assert!(
            text.contains("NIRF__SERVICE__LIMIT") && text.contains("many"),
            "{text}"
        );
        let err = layers()
            .load::<Service>(None, env(&[("NIRF__SERVICE__LISTN", "x")]), &[])
            .expect_err("typo");
        assert!(err.to_string().contains("listn"), "{err}");
        let dir = std::env::temp_dir().join(format!("nirf-settings-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("bad.toml");
        std::fs::write(&file, "[service]\nlimit = \"ten\"\n").expect("write");
        let err = layers()
            .load::<Service>(Some(&file), env(&[]), &[])
            .expect_err("string for a number");
        assert!(
            err.to_string().contains("bad.toml: [service] limit"),
            "the file's key is blamed: {err}"
        );
        // A value that parses but does not fit is blamed on the layer that gave it last.
        let err = layers()
            .load::<Service>(None, env(&[("NIRF__SERVICE__LIMIT", "-3")]), &[])
            .expect_err("negative");
        assert!(
            err.to_string().starts_with("NIRF__SERVICE__LIMIT: limit:"),
            "{err}"
        );
        let err = layers()
            .load::<Service>(
                Some(&file),
                env(&[]),
                &[FlagValue::new("--limit", "limit", serde_json::json!(-1))],
            )
            .expect_err("negative flag over a bad file");
        assert!(err.to_string().starts_with("--limit: limit:"), "{err}");
        std::fs::write(&file, "[store]\nmax_connections = -2\n").expect("write");
        let err = layers()
            .load::<Service>(Some(&file), env(&[]), &[])
            .expect_err("negative in a section");
        assert!(
            err.to_string().starts_with(&format!(
                "{}: [store] max_connections: store.max_connections:",
                file.display()
            )),
            "{err}"
        );
        std::fs::write(&file, "[service\n").expect("write");
        let err = layers()
            .load::<Service>(Some(&file), env(&[]), &[])
            .expect_err("bad toml");
        assert!(matches!(err, SettingsError::Toml { .. }), "{err}");
        let err = layers()
            .load::<Service>(Some(&dir.join("missing.toml")), env(&[]), &[])
            .expect_err("missing");
        assert!(err.to_string().contains("missing.toml"), "{err}");
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
