//! Loading configs from files with errors that name the file and the field.

use std::path::{Path, PathBuf};

use vehicle::Vehicle;

/// A config that cannot be used: which file, which field, why. Nothing has been applied.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {error}")]
    Io { file: String, error: std::io::Error },
    /// Not TOML, unknown key, wrong type: the parser's message carries line and key.
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    /// A field with a value that cannot be used.
    #[error("{file}: {field}: {reason}")]
    Field {
        file: String,
        field: String,
        reason: String,
    },
}

impl ConfigError {
    pub fn field(file: &str, e: vehicle::FieldError) -> Self {
        ConfigError::Field {
            file: file.to_string(),
            field: e.field,
            reason: e.reason,
        }
    }
}

/// Vehicles built into the binary (from `configs/vehicles/`).
pub const BUILTIN_VEHICLES: [(&str, &str); 3] = [
    ("iris", include_str!("../../configs/vehicles/iris.toml")),
    ("x500", include_str!("../../configs/vehicles/x500.toml")),
    ("thesis", include_str!("../../configs/vehicles/thesis.toml")),
];

/// A vehicle by built-in name (iris, x500, thesis) or by path to a vehicle TOML file.
pub fn load_vehicle(name_or_path: &str) -> Result<Vehicle, ConfigError> {
    if let Some((name, text)) = BUILTIN_VEHICLES.iter().find(|(n, _)| *n == name_or_path) {
        return parse_vehicle(&format!("configs/vehicles/{name}.toml (built in)"), text);
    }
    let path = Path::new(name_or_path);
    if !path.exists() {
        let names: Vec<&str> = BUILTIN_VEHICLES.iter().map(|(n, _)| *n).collect();
        return Err(ConfigError::Field {
            file: "(command line)".into(),
            field: "vehicle".into(),
            reason: format!(
                "unknown vehicle `{name_or_path}`: not a built-in ({}) and no such file",
                names.join(", ")
            ),
        });
    }
    let text = read(path)?;
    parse_vehicle(&path.display().to_string(), &text)
}

fn parse_vehicle(file: &str, text: &str) -> Result<Vehicle, ConfigError> {
    let v: Vehicle = parse(text, file)?;
    v.validate().map_err(|e| ConfigError::field(file, e))?;
    Ok(v)
}

/// Parse a TOML config, the parser's message (line, key) under the file's name.
pub fn parse<T: serde::de::DeserializeOwned>(text: &str, file: &str) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| ConfigError::Parse {
        file: file.to_string(),
        message: e.to_string().trim().to_string(),
    })
}

/// One entry of a table array (`[[faults]]`, `[[changes]]`) as its typed struct; a wrong type
/// or a field the struct does not take is named by its path within the entry (empty: the
/// entry itself), with serde's reason.
pub fn typed_entry<T: serde::de::DeserializeOwned>(
    t: &toml::Table,
) -> Result<T, vehicle::FieldError> {
    serde_path_to_error::deserialize(toml::Value::Table(t.clone())).map_err(|e| {
        let path = e.path().to_string();
        // toml adds "in `field`" on a line of its own; the path says it.
        let inner = e.inner().to_string();
        let reason = inner.lines().next().unwrap_or_default().to_string();
        vehicle::FieldError::new(if path == "." { String::new() } else { path }, reason)
    })
}

/// Read a file, naming it on failure.
pub fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
        file: path.display().to_string(),
        error,
    })
}

/// Resolve a path relative to a base file's directory (for `vehicle = "my.toml"` in a scenario).
/// The shipped gains with a (partial) gains file's tables applied; errors name the file and
/// `LAW.key`.
pub fn load_gains_file(path: &Path) -> Result<position_control::gains::GainSet, ConfigError> {
    let file = path.display().to_string();
    let root: toml::Table = parse(&read(path)?, &file)?;
    position_control::gains::GainSet::defaults()
        .with_tables(&root)
        .map_err(|e| ConfigError::field(&file, e))
}

pub fn relative_to(base: &Path, p: &str) -> PathBuf {
    let candidate = Path::new(p);
    if candidate.is_absolute() {
        return candidate.to_path_buf();
    }
    base.parent()
        .map(|d| d.join(candidate))
        .unwrap_or_else(|| candidate.to_path_buf())
}
