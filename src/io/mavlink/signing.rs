//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>) for the
//! controller's link and firmware-sim: the key file, the three modes, and the checks of
//! incoming frames with a reason for every rejection, on top of the `mavlink` crate's
//! [`SigningData`] (SHA-256 signature, 48-bit timestamp, per-stream replay check).
//!
//! Why not the crate's connection-level signing (`MavConnection::setup_signing`): its
//! reader drops a frame whose signature fails without telling the caller, so nothing
//! could count it. Here every frame is read raw, checked with [`Verifier::check`]
//! (the crate's `SigningData::verify_signature`), then parsed; outgoing frames are signed
//! with [`Signer::sign`] (the crate's `SigningData::sign_message`).
//!
//! The key file (named by `[mavlink] signing_key`) holds one of:
//! - 64 hexadecimal digits: the 32-byte secret key itself (`openssl rand -hex 32`);
//! - `passphrase:TEXT`: the key is SHA-256 of TEXT (the bytes after the colon, up to a
//!   final newline), which is what MAVProxy's `signing setup TEXT` and QGroundControl
//!   derive from a passphrase.
//!
//! Surrounding whitespace is ignored. The file must be a regular file of at most 4 KiB,
//! readable by its owner only (no group or other permission bits, e.g. mode 0600).
//! Errors name the file and what is wrong; they never show the key.
//!
//! Timestamps are the crate's: units of 10 us since 2015-01-01 00:00 UTC from the
//! system's wall clock, bumped by one per signed frame so they always increase, and
//! raised to the newest valid timestamp received. They never come from the simulated
//! clock (`--time-scale`), so signing works the same at any time scale. A peer accepts
//! a new stream only if its first timestamp is at most one minute older than the
//! newest it has seen, so both ends need a clock that is set: [`SigningSettings::load`]
//! refuses to sign with a clock before 2015.

use mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
use std::path::{Path, PathBuf};

/// The signature flag of a MAVLink 2 frame's incompatibility flags.
const IFLAG_SIGNED: u8 = 0x01;

/// Largest key file read, bytes.
const MAX_KEY_FILE_BYTES: u64 = 4096;

/// The prefix of a passphrase key file.
const PASSPHRASE_PREFIX: &str = "passphrase:";

/// Seconds from the Unix epoch to 2015-01-01 00:00 UTC, the signing timestamps' epoch.
const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// What a link does about signatures.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SigningMode {
    /// No signing: frames go out unsigned and signatures on incoming frames are not
    /// checked.
    #[default]
    Off,
    /// Sign every outgoing frame; accept unsigned incoming frames, but reject signed
    /// ones whose signature or timestamp is wrong.
    Sign,
    /// Sign every outgoing frame and accept only correctly signed incoming frames.
    Require,
}

impl SigningMode {
    /// The mode's name as written in a config file.
    pub fn as_str(self) -> &'static str {
        match self {
            SigningMode::Off => "off",
            SigningMode::Sign => "sign",
            SigningMode::Require => "require",
        }
    }
}

/// A key file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    /// The file could not be opened or read (missing, no permission).
    #[error("signing key {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The path is not a regular file.
    #[error("signing key {path}: not a regular file")]
    NotAFile {
        /// The file.
        path: PathBuf,
    },
    /// Group or others may access the file.
    #[error(
        "signing key {path}: mode {mode:04o} lets group or others access it; expected owner-only (chmod 600 {path})"
    )]
    Permissions {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The file is larger than a key file can be.
    #[error("signing key {path}: {bytes} bytes; expected at most 4096")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
    },
    /// The contents are neither 64 hex digits nor `passphrase:TEXT`.
    #[error(
        "signing key {path}: {found}; expected 64 hexadecimal digits (the 32-byte key) or passphrase:TEXT"
    )]
    Format {
        /// The file.
        path: PathBuf,
        /// What was found instead (never the key).
        found: String,
    },
    /// `passphrase:` with nothing after it.
    #[error("signing key {path}: the passphrase is empty")]
    EmptyPassphrase {
        /// The file.
        path: PathBuf,
    },
}

/// A 32-byte MAVLink 2 signing secret key.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// A key from its 32 bytes.
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// The key MAVProxy and QGroundControl derive from a passphrase: SHA-256 of its
    /// UTF-8 bytes.
    pub fn from_passphrase(passphrase: &str) -> Self {
        use sha2::Digest;
        let digest = sha2::Sha256::digest(passphrase.as_bytes());
        let mut key = [0u8; 32];
        key.copy_from_slice(&digest);
        Self(key)
    }

    /// The key's bytes.
    pub fn bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Reads a key file (see the module documentation for the format), checking that it
    /// is a regular, owner-only file of at most 4 KiB.
    pub fn load(path: &Path) -> Result<Self, KeyFileError> {
        use std::io::Read;
        let io = |source| KeyFileError::Io {
            path: path.to_path_buf(),
            source,
        };
        // Checked on the opened file, so the file read is the file checked.
        let mut file = std::fs::File::open(path).map_err(io)?;
        let meta = file.metadata().map_err(io)?;
        if !meta.is_file() {
            return Err(KeyFileError::NotAFile {
                path: path.to_path_buf(),
            });
        }
        check_owner_only(path, &meta)?;
        if meta.len() > MAX_KEY_FILE_BYTES {
            return Err(KeyFileError::TooLarge {
                path: path.to_path_buf(),
                bytes: meta.len(),
            });
        }
        let mut bytes = Vec::with_capacity(meta.len() as usize);
        file.by_ref()
            .take(MAX_KEY_FILE_BYTES + 1)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        Self::parse(&bytes, path)
    }

    /// Parses key file contents; `path` only names the file in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Self, KeyFileError> {
        let format = |found: String| KeyFileError::Format {
            path: path.to_path_buf(),
            found,
        };
        let Ok(text) = std::str::from_utf8(bytes) else {
            return Err(format(format!(
                "{} bytes that are not UTF-8 text",
                bytes.len()
            )));
        };
        if let Some(rest) = text.trim_start().strip_prefix(PASSPHRASE_PREFIX) {
            let passphrase = rest
                .strip_suffix("\r\n")
                .or_else(|| rest.strip_suffix('\n'))
                .unwrap_or(rest);
            if passphrase.is_empty() {
                return Err(KeyFileError::EmptyPassphrase {
                    path: path.to_path_buf(),
                });
            }
            return Ok(Self::from_passphrase(passphrase));
        }
        let hex = text.trim();
        if hex.len() != 64 {
            return Err(format(format!("{} characters", hex.len())));
        }
        if let Some(bad) = hex.chars().position(|c| !c.is_ascii_hexdigit()) {
            return Err(format(format!(
                "64 characters, character {} not a hexadecimal digit",
                bad + 1
            )));
        }
        let mut key = [0u8; 32];
        for (i, byte) in key.iter_mut().enumerate() {
            // Checked above: every character is an ASCII hex digit.
            *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                .map_err(|_| format("64 characters that are not all hexadecimal".into()))?;
        }
        Ok(Self(key))
    }
}

#[cfg(unix)]
fn check_owner_only(path: &Path, meta: &std::fs::Metadata) -> Result<(), KeyFileError> {
    use std::os::unix::fs::PermissionsExt;
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(KeyFileError::Permissions {
            path: path.to_path_buf(),
            mode,
        });
    }
    Ok(())
}

#[cfg(not(unix))]
fn check_owner_only(_path: &Path, _meta: &std::fs::Metadata) -> Result<(), KeyFileError> {
    Ok(())
}

/// Signing could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The key file is unusable.
    #[error(transparent)]
    Key(#[from] KeyFileError),
    /// The system clock is before 2015, the signing timestamps' epoch: every peer
    /// would reject our frames as too old.
    #[error(
        "signing needs a set system clock: it reads {unix_s} s since 1970, before 2015-01-01 (the signing timestamps' epoch)"
    )]
    ClockNotSet {
        /// The clock's reading, s since the Unix epoch.
        unix_s: u64,
    },
}

/// A link's signing settings, loaded: the mode, the key and our link id.
#[derive(Clone, Debug)]
pub struct SigningSettings {
    /// What the link does.
    pub mode: SigningMode,
    /// The secret key.
    pub key: SigningKey,
    /// Our link id (the signature's link id byte), 0-255.
    pub link_id: u8,
}

impl SigningSettings {
    /// Loads the key for `mode` (None for [`SigningMode::Off`]) and checks the clock.
    pub fn load(
        mode: SigningMode,
        key_file: &Path,
        link_id: u8,
    ) -> Result<Option<Self>, SigningError> {
        if mode == SigningMode::Off {
            return Ok(None);
        }
        let key = SigningKey::load(key_file)?;
        let unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        if unix_s < SIGNING_EPOCH_UNIX_S {
            return Err(SigningError::ClockNotSet { unix_s });
        }
        Ok(Some(Self { mode, key, link_id }))
    }

    /// The signer for outgoing frames and the verifier for incoming ones. Each has its
    /// own crate state (and lock), so a receive thread verifying never holds up a
    /// sender.
    pub fn split(&self) -> (Signer, Verifier) {
        let config = || {
            SigningConfig::new(
                *self.key.bytes(),
                self.link_id,
                true,
                self.mode == SigningMode::Sign,
            )
        };
        (
            Signer {
                data: SigningData::from_config(config()),
            },
            Verifier {
                data: SigningData::from_config(config()),
                key: self.key.clone(),
                allow_unsigned: self.mode == SigningMode::Sign,
            },
        )
    }
}

/// Signs outgoing frames.
pub struct Signer {
    data: SigningData,
}

impl Signer {
    /// Serializes `msg` into `frame` as a signed MAVLink 2 frame: the crate sets the
    /// signature flag, and signs with the next timestamp and our link id. No heap
    /// allocation; takes the signer's own (uncontended) lock.
    pub fn sign<M: mavlink::Message>(
        &self,
        frame: &mut MAVLinkV2MessageRaw,
        header: mavlink::MavHeader,
        msg: &M,
    ) {
        frame.serialize_message_for_signing(header, msg);
        self.data.sign_message(frame);
    }
}

/// Why an incoming frame was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignatureReject {
    /// Unsigned (or MAVLink 1) while signing is required.
    Unsigned,
    /// Signed, but the signature does not match our key (another key, or altered).
    BadSignature,
    /// Signed with our key, but its timestamp is not newer than the last one of its
    /// stream (link id, system, component), or a new stream starts more than a minute
    /// in the past: a replay.
    StaleTimestamp,
}

/// Checks incoming frames.
pub struct Verifier {
    data: SigningData,
    key: SigningKey,
    allow_unsigned: bool,
}

impl Verifier {
    /// Accepts or rejects one CRC-valid MAVLink 2 frame, following the crate's rules
    /// (`SigningData::verify_signature`): a signed frame needs a valid signature and a
    /// timestamp newer than its stream's last; an unsigned one needs
    /// [`SigningMode::Sign`]. A valid frame advances its stream's timestamp. Runs on the
    /// receive side only (the crate keeps streams in a map that grows on the first valid
    /// frame of each new stream, which only key holders can make).
    pub fn check(&self, frame: &MAVLinkV2MessageRaw) -> Result<(), SignatureReject> {
        if self.data.verify_signature(frame) {
            return Ok(());
        }
        if frame.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return Err(SignatureReject::Unsigned);
        }
        let mut signature = [0u8; 6];
        frame.calculate_signature(self.key.bytes(), &mut signature);
        if signature[..] == *frame.signature_value() {
            Err(SignatureReject::StaleTimestamp)
        } else {
            Err(SignatureReject::BadSignature)
        }
    }

    /// Checks a MAVLink 1 frame: accepted only when unsigned frames are.
    pub fn check_v1(&self) -> Result<(), SignatureReject> {
        if self.allow_unsigned {
            Ok(())
        } else {
            Err(SignatureReject::Unsigned)
        }
    }
}

/// Rejected incoming frames, by reason.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SignatureRejects {
    /// Unsigned frames while signing is required.
    pub unsigned: u64,
    /// Frames with a signature that does not match the key.
    pub bad_signature: u64,
    /// Correctly signed frames with an old timestamp (replays).
    pub stale_timestamp: u64,
}

impl SignatureRejects {
    /// Counts one rejection.
    pub fn count(&mut self, reject: SignatureReject) {
        match reject {
            SignatureReject::Unsigned => self.unsigned += 1,
            SignatureReject::BadSignature => self.bad_signature += 1,
            SignatureReject::StaleTimestamp => self.stale_timestamp += 1,
        }
    }

    /// All rejections.
    pub fn total(&self) -> u64 {
        self.unsigned + self.bad_signature + self.stale_timestamp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::common::{
        HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
    };

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("ap-signing-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn write_key(dir: &Path, name: &str, contents: &[u8], mode: u32) -> PathBuf {
        use std::os::unix::fs::PermissionsExt;
        let path = dir.join(name);
        std::fs::write(&path, contents).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
        path
    }

    const HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    #[test]
    fn hex_and_passphrase_key_files_load() {
        let dir = temp_dir("load");
        let hex = write_key(&dir, "hex.key", format!("{HEX}\n").as_bytes(), 0o600);
        let key = SigningKey::load(&hex).unwrap();
        assert_eq!(key.bytes()[..4], [0, 1, 2, 3]);
        assert_eq!(key.bytes()[31], 0x1f);
        let upper = write_key(&dir, "upper.key", HEX.to_uppercase().as_bytes(), 0o400);
        assert_eq!(SigningKey::load(&upper).unwrap(), key);
        // MAVProxy: `signing setup secret` -> sha256("secret").
        let pass = write_key(&dir, "pass.key", b"passphrase:secret\n", 0o600);
        let k = SigningKey::load(&pass).unwrap();
        assert_eq!(
            k.bytes()[..4],
            [0x2b, 0xb8, 0x0d, 0x53],
            "sha256(\"secret\") = 2bb80d53..."
        );
        assert_eq!(k, SigningKey::from_passphrase("secret"));
        // Spaces inside a passphrase are part of it.
        let spaced = write_key(&dir, "spaced.key", b"passphrase:a b", 0o600);
        assert_eq!(
            SigningKey::load(&spaced).unwrap(),
            SigningKey::from_passphrase("a b")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn key_files_readable_by_group_or_others_are_refused_with_their_mode() {
        let dir = temp_dir("perm");
        for mode in [0o644, 0o640, 0o604, 0o660, 0o601] {
            let path = write_key(&dir, "k.key", HEX.as_bytes(), mode);
            let e = SigningKey::load(&path).unwrap_err();
            let msg = e.to_string();
            assert!(
                matches!(e, KeyFileError::Permissions { mode: m, .. } if m == mode),
                "{msg}"
            );
            assert!(
                msg.contains("k.key") && msg.contains(&format!("{mode:04o}")),
                "{msg}"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_wrong_length_bad_digits_and_directories_are_named() {
        let dir = temp_dir("bad");
        let missing = SigningKey::load(&dir.join("none.key")).unwrap_err();
        assert!(matches!(missing, KeyFileError::Io { .. }));
        assert!(missing.to_string().contains("none.key"), "{missing}");
        let short = write_key(&dir, "short.key", &HEX.as_bytes()[..62], 0o600);
        let msg = SigningKey::load(&short).unwrap_err().to_string();
        assert!(
            msg.contains("short.key") && msg.contains("62 characters"),
            "{msg}"
        );
        let mut bad = HEX.as_bytes().to_vec();
        bad[10] = b'g';
        let bad = write_key(&dir, "bad.key", &bad, 0o600);
        let msg = SigningKey::load(&bad).unwrap_err().to_string();
        assert!(msg.contains("character 11"), "{msg}");
        assert!(!msg.contains("0a0b"), "the key is never shown: {msg}");
        let binary = write_key(&dir, "bin.key", &[0xff; 32], 0o600);
        assert!(
            SigningKey::load(&binary)
                .unwrap_err()
                .to_string()
                .contains("not UTF-8")
        );
        let empty = write_key(&dir, "empty.key", b"passphrase:\n", 0o600);
        assert!(matches!(
            SigningKey::load(&empty),
            Err(KeyFileError::EmptyPassphrase { .. })
        ));
        let big = write_key(&dir, "big.key", &[b'a'; 5000], 0o600);
        assert!(matches!(
            SigningKey::load(&big),
            Err(KeyFileError::TooLarge { bytes: 5000, .. })
        ));
        assert!(matches!(
            SigningKey::load(&dir),
            Err(KeyFileError::NotAFile { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn off_loads_nothing_and_on_needs_the_file() {
        let none = Path::new("/nonexistent/key");
        assert!(
            SigningSettings::load(SigningMode::Off, none, 0)
                .unwrap()
                .is_none()
        );
        assert!(matches!(
            SigningSettings::load(SigningMode::Require, none, 0),
            Err(SigningError::Key(KeyFileError::Io { .. }))
        ));
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn settings(mode: SigningMode, key: u8) -> SigningSettings {
        SigningSettings {
            mode,
            key: SigningKey::from_bytes([key; 32]),
            link_id: 3,
        }
    }

    const HEADER: MavHeader = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };

    #[test]
    fn signed_frames_pass_and_unsigned_wrong_key_and_replayed_ones_are_rejected() {
        let (signer, _) = settings(SigningMode::Require, 7).split();
        let (_, verifier) = settings(SigningMode::Require, 7).split();
        let mut frame = MAVLinkV2MessageRaw::new();
        signer.sign(&mut frame, HEADER, &heartbeat());
        assert_eq!(frame.incompatibility_flags() & IFLAG_SIGNED, IFLAG_SIGNED);
        assert_eq!(frame.signature_link_id(), 3);
        assert_eq!(verifier.check(&frame), Ok(()));
        // The same frame again: a replay.
        assert_eq!(verifier.check(&frame), Err(SignatureReject::StaleTimestamp));
        let mut next = MAVLinkV2MessageRaw::new();
        signer.sign(&mut next, HEADER, &heartbeat());
        assert!(next.signature_timestamp() > frame.signature_timestamp());
        assert_eq!(verifier.check(&next), Ok(()));
        // Another key.
        let (other, _) = settings(SigningMode::Require, 8).split();
        let mut forged = MAVLinkV2MessageRaw::new();
        other.sign(&mut forged, HEADER, &heartbeat());
        assert_eq!(verifier.check(&forged), Err(SignatureReject::BadSignature));
        // A signed frame with one payload byte changed and its CRC left: a bad signature.
        let mut altered = MAVLinkV2MessageRaw::new();
        signer.sign(&mut altered, HEADER, &heartbeat());
        altered.as_mut_slice()[10] ^= 1;
        assert_eq!(verifier.check(&altered), Err(SignatureReject::BadSignature));
        // Unsigned.
        let mut plain = MAVLinkV2MessageRaw::new();
        plain.serialize_message(HEADER, &heartbeat());
        assert_eq!(verifier.check(&plain), Err(SignatureReject::Unsigned));
        assert_eq!(verifier.check_v1(), Err(SignatureReject::Unsigned));
    }

    #[test]
    fn sign_mode_accepts_unsigned_but_still_rejects_bad_signatures() {
        let (_, verifier) = settings(SigningMode::Sign, 7).split();
        let mut plain = MAVLinkV2MessageRaw::new();
        plain.serialize_message(HEADER, &heartbeat());
        assert_eq!(verifier.check(&plain), Ok(()));
        assert_eq!(verifier.check_v1(), Ok(()));
        let (other, _) = settings(SigningMode::Sign, 9).split();
        let mut forged = MAVLinkV2MessageRaw::new();
        other.sign(&mut forged, HEADER, &heartbeat());
        assert_eq!(verifier.check(&forged), Err(SignatureReject::BadSignature));
    }

    #[test]
    fn timestamps_are_wall_clock_10us_since_2015_and_increase_per_frame() {
        let (signer, _) = settings(SigningMode::Require, 7).split();
        let now_10us = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_micros() as u64
            / 10
            - SIGNING_EPOCH_UNIX_S * 100_000;
        let mut last = 0;
        for _ in 0..1000 {
            let mut f = MAVLinkV2MessageRaw::new();
            signer.sign(&mut f, HEADER, &heartbeat());
            let t = f.signature_timestamp();
            assert!(t > last, "strictly increasing");
            last = t;
        }
        // Within 10 s of the wall clock (1000 frames add at most 1000 ticks = 10 ms).
        assert!(last.abs_diff(now_10us) < 1_000_000, "{last} vs {now_10us}");
    }

    #[test]
    fn a_new_stream_more_than_a_minute_older_than_the_newest_seen_is_rejected() {
        let (_, verifier) = settings(SigningMode::Require, 7).split();
        let key = SigningKey::from_bytes([7; 32]);
        let signed_at = |ts: u64, component: u8| {
            let mut f = MAVLinkV2MessageRaw::new();
            f.serialize_message_for_signing(
                MavHeader {
                    component_id: component,
                    ..HEADER
                },
                &heartbeat(),
            );
            f.signature_timestamp_bytes_mut()
                .copy_from_slice(&ts.to_le_bytes()[..6]);
            let mut sig = [0u8; 6];
            f.calculate_signature(key.bytes(), &mut sig);
            f.signature_value_mut().copy_from_slice(&sig);
            f
        };
        let now = {
            let (signer, _) = settings(SigningMode::Require, 7).split();
            let mut f = MAVLinkV2MessageRaw::new();
            signer.sign(&mut f, HEADER, &heartbeat());
            f.signature_timestamp()
        };
        // 2 minutes in the past, a stream never seen: refused as stale.
        assert_eq!(
            verifier.check(&signed_at(now - 12_000_000, 5)),
            Err(SignatureReject::StaleTimestamp)
        );
        // 10 s in the past is fine for a new stream.
        assert_eq!(verifier.check(&signed_at(now - 1_000_000, 6)), Ok(()));
    }
}
