//! TOML configuration files: loading with errors that name the file, the key and the
//! problem, and range validation of every value.

use crate::world::EstimatorParams;
use std::path::{Path, PathBuf};

/// Loading a configuration file failed.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("reading config {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("config {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A value is outside its range.
    #[error("config {path}: [{table}] {problem}")]
    Range {
        /// The file.
        path: PathBuf,
        /// The TOML table holding the value.
        table: &'static str,
        /// What is wrong.
        problem: crate::world::estimator::ParamError,
    },
}

/// The synthetic world's settings (`config/world.toml`).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// The simulated estimator.
    pub estimator: EstimatorParams,
}

impl WorldConfig {
    /// Reads and validates a world config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and validates world config text; `path` only names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        cfg.estimator
            .validate()
            .map_err(|problem| ConfigError::Range {
                path: path.to_path_buf(),
                table: "estimator",
                problem,
            })?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_world_config_equals_the_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/world.toml");
        assert_eq!(WorldConfig::load(&path).unwrap(), WorldConfig::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let e =
            WorldConfig::parse("[estimator]\nnoise_mn = 3.0\n", Path::new("w.toml")).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("w.toml") && msg.contains("noise_mn"), "{msg}");
    }

    #[test]
    fn out_of_range_and_nan_values_are_named() {
        for text in [
            "[estimator]\nswap_probability = 1.5\n",
            "[estimator]\nswap_probability = nan\n",
        ] {
            let msg = WorldConfig::parse(text, Path::new("w.toml"))
                .unwrap_err()
                .to_string();
            assert!(
                msg.contains("swap_probability") && msg.contains("0..=1"),
                "{msg}"
            );
        }
    }

    #[test]
    fn wrong_type_is_named() {
        let msg = WorldConfig::parse("[estimator]\nbias_mm = \"big\"\n", Path::new("w.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("bias_mm"), "{msg}");
    }
}
