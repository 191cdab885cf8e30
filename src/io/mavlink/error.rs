//! The errors of opening a link ([`LinkError`]) and of sending on it ([`SendError`]).

use super::config::LinkConfigError;
use super::signing::SigningError;
use std::io;

/// Opening a link failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] LinkConfigError),
    /// The endpoint could not be parsed or opened (port in use, no such device).
    #[error("opening MAVLink endpoint {endpoint}: {source}")]
    Endpoint {
        /// The endpoint string.
        endpoint: String,
        /// The OS or parser error.
        source: io::Error,
    },
    /// The receive thread could not be started.
    #[error("starting the MAVLink receive thread: {0}")]
    Spawn(io::Error),
    /// Signing is on, but its key file or the clock is unusable.
    #[error("[mavlink] signing = {mode:?}: {source}")]
    Signing {
        /// The configured mode.
        mode: &'static str,
        /// What is wrong (names the key file).
        source: SigningError,
    },
}

/// A message could not be sent. Counted in [`LinkCounters`](super::LinkCounters) as well.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// A value to send is NaN or infinite; nothing was sent.
    #[error("not sent: {field} is not finite")]
    NonFinite {
        /// The argument.
        field: &'static str,
    },
    /// The send queue is full (the send thread has fallen behind); nothing was sent.
    #[error("not sent: the send queue is full")]
    QueueFull,
}
