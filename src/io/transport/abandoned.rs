//! Shared memory that a killed process left half-created, found and removed.
//!
//! iceoryx2 0.10 creates a POSIX shared-memory object write-only, sizes it, initialises
//! it and only then makes it readable. A process killed between the create and the size
//! (seen once: firmware-sim killed by SIGKILL while it created its `ground_truth`
//! service) leaves a zero-byte, write-only object behind, and iceoryx2's open of such an
//! object retries forever (its `MappingSizeIsZero` case never checks the timeout). Every
//! later node creation on the host then hangs in its dead-node clean-up, and the service
//! can never be opened again.
//!
//! The same kill can land earlier, while the service's static config (a file) is still
//! in its creation state (owner read-write; a finished one is read-only): every later
//! `open_or_create` of that service then waits for a creation that never ends.
//!
//! A creation takes milliseconds, so such an object still unfinished after
//! [`ABANDONED_AFTER`] was abandoned: it is removed (when it was a service's dynamic
//! config, with the service's static config) so the service can be created anew.
//! Younger ones are counted and left to their creator.

use iceoryx2::config::Config;
use iceoryx2::prelude::SemanticString;
use std::collections::HashSet;
use std::os::unix::fs::MetadataExt;
use std::path::Path;
use std::time::{Duration, SystemTime};

/// Age after which a zero-byte, unreadable iceoryx2 object is taken as abandoned.
pub const ABANDONED_AFTER: Duration = Duration::from_secs(3);

/// Where Linux keeps POSIX shared-memory objects.
const SHM_DIR: &str = "/dev/shm";

/// Permission bits of a static config file while iceoryx2 creates it (its
/// `INIT_PERMISSIONS`); a finished one is read-only.
const STATIC_IN_CREATION: u32 = 0o600;

/// What one [`repair`] saw.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Repair {
    /// Abandoned objects removed (each static config removed with its dynamic config
    /// counts once more).
    pub removed: usize,
    /// Unfinished objects younger than the age limit: a creation may be in progress, so
    /// a dead-node clean-up now could hang on them.
    pub young: usize,
}

/// Removes the abandoned creations of iceoryx2 objects named with `config`'s prefix.
pub fn repair(config: &Config) -> Repair {
    repair_in(
        Path::new(SHM_DIR),
        config,
        ABANDONED_AFTER,
        SystemTime::now(),
    )
}

/// [`repair`] over the shared-memory directory `shm`, at time `now`.
fn repair_in(shm: &Path, config: &Config, min_age: Duration, now: SystemTime) -> Repair {
    let prefix = String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned();
    let dynamic_suffix = String::from_utf8_lossy(
        config
            .global
            .service
            .dynamic_config_storage_suffix
            .as_bytes(),
    )
    .into_owned();
    let mut report = Repair::default();
    let mut dead_services = HashSet::new();
    let Ok(entries) = std::fs::read_dir(shm) else {
        return report;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with(&prefix) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        if meta.len() != 0 || meta.mode() & 0o400 != 0 {
            continue;
        }
        let age = age(&meta, now);
        if age < min_age {
            report.young += 1;
            continue;
        }
        match std::fs::remove_file(entry.path()) {
            Ok(()) => {
                tracing::warn!(
                    "removed {}: an iceoryx2 object abandoned half-created {:.0} s ago",
                    entry.path().display(),
                    age.as_secs_f64()
                );
                report.removed += 1;
                if let Some(id) = name
                    .strip_suffix(dynamic_suffix.as_str())
                    .and_then(|s| s.rsplit('_').next())
                    .and_then(|id| id.parse::<u128>().ok())
                {
                    dead_services.insert(id);
                }
            }
            Err(e) => tracing::warn!(
                "could not remove the abandoned iceoryx2 object {}: {e}",
                entry.path().display()
            ),
        }
    }
    let dir = config.global.service_dir();
    let dir = Path::new(std::str::from_utf8(dir.as_bytes()).unwrap_or_default());
    repair_static_configs(dir, config, &dead_services, min_age, now, &mut report);
    report
}

/// Removes the static service configs in `dir` left in their creation state for
/// `min_age`, and those whose unique service id is in `dead` (their dynamic config was
/// abandoned).
fn repair_static_configs(
    dir: &Path,
    config: &Config,
    dead: &HashSet<u128>,
    min_age: Duration,
    now: SystemTime,
    report: &mut Repair,
) {
    let prefix = String::from_utf8_lossy(config.global.prefix.as_bytes()).into_owned();
    let suffix = String::from_utf8_lossy(
        config
            .global
            .service
            .static_config_storage_suffix
            .as_bytes(),
    )
    .into_owned();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.starts_with(&prefix) || !name.ends_with(&suffix) {
            continue;
        }
        let Ok(meta) = entry.metadata() else { continue };
        let why = if meta.mode() & 0o777 == STATIC_IN_CREATION {
            if age(&meta, now) < min_age {
                report.young += 1;
                continue;
            }
            "its creation was abandoned"
        } else if !dead.is_empty()
            && std::fs::read_to_string(entry.path())
                .ok()
                .and_then(|text| unique_service_id(&text))
                .is_some_and(|id| dead.contains(&id))
        {
            "the creation of its dynamic config was abandoned"
        } else {
            continue;
        };
        if std::fs::remove_file(entry.path()).is_ok() {
            tracing::warn!(
                "removed the static config {} of a service: {why}",
                entry.path().display()
            );
            report.removed += 1;
        }
    }
}

/// How long ago `meta`'s file was last modified (zero if in the future or unknown).
fn age(meta: &std::fs::Metadata, now: SystemTime) -> Duration {
    meta.modified()
        .ok()
        .and_then(|m| now.duration_since(m).ok())
        .unwrap_or_default()
}

/// The unique service id a static config names, as iceoryx2 spells it in the dynamic
/// config's object name: `unique_value << 64 | payload_value`.
fn unique_service_id(static_config: &str) -> Option<u128> {
    let table: toml::Table = static_config.parse().ok()?;
    let id = table.get("unique_service_id")?.as_table()?;
    let part = |key: &str| {
        id.get(key)?
            .as_integer()
            .and_then(|v| u64::try_from(v).ok())
    };
    Some((u128::from(part("unique_value")?) << 64) | u128::from(part("payload_value")?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::{File, Permissions};
    use std::os::unix::fs::PermissionsExt;

    /// A config whose root (static configs) is `root`, with the prefix `prefix`.
    fn config(root: &Path, prefix: &str) -> Config {
        let mut config = Config::default();
        let root = format!("{}/", root.display());
        config
            .global
            .set_root_path(&SemanticString::new(root.as_bytes()).unwrap());
        config.global.prefix = SemanticString::new(prefix.as_bytes()).unwrap();
        config
    }

    fn touch(path: &Path, mode: u32, bytes: usize) {
        std::fs::write(path, vec![0u8; bytes]).unwrap();
        std::fs::set_permissions(path, Permissions::from_mode(mode)).unwrap();
    }

    const STATIC: &str = "service_hash = \"95aa\"\nservice_name = \"p/ground_truth\"\n\n\
        [unique_service_id]\npayload_value = 227238696632527608\nunique_value = 12884917972\n";

    #[test]
    fn the_unique_id_is_read_as_iceoryx2_names_the_dynamic_config() {
        assert_eq!(
            unique_service_id(STATIC),
            Some(237684784240451933021692570360)
        );
        assert_eq!(unique_service_id("not toml ["), None);
        assert_eq!(
            unique_service_id("[unique_service_id]\nunique_value = 1\n"),
            None
        );
    }

    #[test]
    fn old_abandoned_objects_go_with_their_static_config_and_young_ones_stay() {
        let dir = std::env::temp_dir().join(format!("ap-abandoned-{}", std::process::id()));
        let (shm, root) = (dir.join("shm"), dir.join("root"));
        std::fs::create_dir_all(&shm).unwrap();
        std::fs::create_dir_all(root.join("services")).unwrap();
        let config = config(&root, "tst_");
        let abandoned = shm.join("tst_1124_237684784240451933021692570360.dynamic");
        touch(&abandoned, 0o200, 0);
        let other_prefix = shm.join("iox2_1124_237684784240451933021692570360.dynamic");
        touch(&other_prefix, 0o200, 0);
        let finished = shm.join("tst_1124_79228459211915012635562683128.dynamic");
        touch(&finished, 0o600, 64);
        let dead_static = root.join("services/tst_95aa.service");
        std::fs::write(&dead_static, STATIC).unwrap();
        std::fs::set_permissions(&dead_static, Permissions::from_mode(0o400)).unwrap();
        let live_static = root.join("services/tst_fc2e.service");
        std::fs::write(&live_static, STATIC.replace("12884917972", "4294983380")).unwrap();
        std::fs::set_permissions(&live_static, Permissions::from_mode(0o400)).unwrap();
        let unfinished_static = root.join("services/tst_6d3d.service");
        touch(&unfinished_static, STATIC_IN_CREATION, 0);
        let created = File::open(&abandoned)
            .unwrap()
            .metadata()
            .unwrap()
            .modified()
            .unwrap();

        let young = repair_in(
            &shm,
            &config,
            ABANDONED_AFTER,
            created + Duration::from_secs(1),
        );
        assert_eq!(
            young,
            Repair {
                removed: 0,
                young: 2
            }
        );
        assert!(abandoned.exists() && dead_static.exists() && unfinished_static.exists());

        let old = repair_in(
            &shm,
            &config,
            ABANDONED_AFTER,
            created + Duration::from_secs(4),
        );
        assert_eq!(
            old,
            Repair {
                removed: 3,
                young: 0
            }
        );
        assert!(!abandoned.exists() && !dead_static.exists() && !unfinished_static.exists());
        assert!(finished.exists() && live_static.exists() && other_prefix.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
