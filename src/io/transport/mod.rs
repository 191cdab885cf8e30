//! iceoryx2 shared-memory transport for the [`crate::msg`] (an adapter).
//!
//! Every service name is `<prefix>/<topic>`, so several vehicles can share one host.
//! All services use the same settings, so either side may create them: newest-wins
//! buffers (safe overflow) of [`SUBSCRIBER_BUFFER`] samples and a history of 1 so a late
//! subscriber gets the last sample at once. Reading never blocks: subscribers poll.
//! Beside a topic, an event service of the same name (iceoryx2's defaults) lets a
//! publisher notify after each sample ([`Transport::notifier`]), so that a waiting
//! reader wakes at once ([`Transport::listener`]).
//!
//! Signal handling is left to the application (iceoryx2's own handler is disabled), so
//! Ctrl-C goes through one path that drops the node and removes its shared memory.
//!
//! Dead nodes (crashed processes) are cleaned up here, not by iceoryx2 on its own: its
//! automatic clean-ups are off, and [`Transport::new`] and
//! [`Transport::cleanup_dead_nodes`] first remove what a process killed in the middle of
//! a creation left behind (see `abandoned`), on which iceoryx2 0.10 would hang forever.

mod abandoned;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;

/// Samples a subscriber buffers before the oldest is overwritten.
pub const SUBSCRIBER_BUFFER: usize = 2;

/// Topic (service) names below the prefix.
pub mod topic {
    /// Perception or virtual camera -> controller.
    pub const OBSERVATION: &str = "observation";
    /// Controller -> recorder / evaluator, one per active-view.
    pub const FUSED_ESTIMATE: &str = "fused_estimate";
    /// Controller -> recorder, one per cycle.
    pub const STAGE_TIMINGS: &str = "stage_timings";
    /// Simulator -> evaluator only (never the controller).
    pub const GROUND_TRUTH: &str = "ground_truth";
}

/// A transport operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The prefix or topic makes an invalid iceoryx2 service or node name.
    #[error("invalid iceoryx2 name `{name}`: {message}")]
    Name {
        /// The name.
        name: String,
        /// Why iceoryx2 rejected it.
        message: String,
    },
    /// The node could not be created (e.g. /dev/shm missing or not writable).
    #[error("creating iceoryx2 node `{name}`: {message} (is /dev/shm mounted and writable?)")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        message: String,
    },
    /// A service could not be opened or created (e.g. a peer uses another payload type).
    #[error("opening iceoryx2 service `{service}`: {message}")]
    Service {
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        message: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("creating a {port} on `{service}`: {message}")]
    Port {
        /// "publisher", "subscriber", "notifier" or "listener".
        port: &'static str,
        /// Full service name.
        service: String,
        /// iceoryx2's error.
        message: String,
    },
}

/// One process's iceoryx2 node with the configured service prefix.
pub struct Transport {
    node: Node<ipc::Service>,
    prefix: String,
}

impl Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("prefix", &self.prefix)
            .finish()
    }
}

impl Transport {
    /// Creates this process's node, named `<prefix>/<node>`, after removing the dead
    /// nodes of crashed processes on this host. Waits (at most
    /// [`abandoned::ABANDONED_AFTER`] and a second) while a half-created object may
    /// still be in its creator's hands.
    pub fn new(prefix: &str, node: &str) -> Result<Self, TransportError> {
        let full = format!("{prefix}/{node}");
        let name = NodeName::new(&full).map_err(|e| TransportError::Name {
            name: full.clone(),
            message: format!("{e:?}"),
        })?;
        let mut config = Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        let give_up = std::time::Instant::now() + abandoned::ABANDONED_AFTER * 2;
        while abandoned::repair(&config).young > 0 && std::time::Instant::now() < give_up {
            // Start-up only: the creator finishes in microseconds or the object ages out.
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::Node {
                name: full,
                message: format!("{e:?}"),
            })?;
        let transport = Self {
            node,
            prefix: prefix.to_string(),
        };
        transport.cleanup_dead_nodes();
        Ok(transport)
    }

    /// The service prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn service<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        ),
        TransportError,
    > {
        let full = format!("{}/{topic}", self.prefix);
        let name: ServiceName = full.as_str().try_into().map_err(|e| TransportError::Name {
            name: full.clone(),
            message: format!("{e:?}"),
        })?;
        let service = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(1)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .max_publishers(2)
            .max_subscribers(8)
            .max_nodes(16)
            .open_or_create()
            .map_err(|e| TransportError::Service {
                service: full.clone(),
                message: format!("{e:?}"),
            })?;
        Ok((full, service))
    }

    /// A publisher on `<prefix>/<topic>` for payload type `T`.
    pub fn publisher<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
    ) -> Result<Publisher<ipc::Service, T, ()>, TransportError> {
        let (full, service) = self.service::<T>(topic)?;
        service
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| TransportError::Port {
                port: "publisher",
                service: full,
                message: format!("{e:?}"),
            })
    }

    /// A subscriber on `<prefix>/<topic>` for payload type `T`.
    pub fn subscriber<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
    ) -> Result<Subscriber<ipc::Service, T, ()>, TransportError> {
        let (full, service) = self.service::<T>(topic)?;
        service
            .subscriber_builder()
            .create()
            .map_err(|e| TransportError::Port {
                port: "subscriber",
                service: full,
                message: format!("{e:?}"),
            })
    }

    /// The event service `<prefix>/<topic>` beside the topic, with iceoryx2's default
    /// settings (so a Python peer opens it with `event().open_or_create()`).
    fn event_service(
        &self,
        topic: &str,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        TransportError,
    > {
        let full = format!("{}/{topic}", self.prefix);
        let name: ServiceName = full.as_str().try_into().map_err(|e| TransportError::Name {
            name: full.clone(),
            message: format!("{e:?}"),
        })?;
        let service = self
            .node
            .service_builder(&name)
            .event()
            .open_or_create()
            .map_err(|e| TransportError::Service {
                service: full.clone(),
                message: format!("{e:?}"),
            })?;
        Ok((full, service))
    }

    /// A notifier on the event service beside `<prefix>/<topic>`: a publisher of the
    /// topic notifies after each sample it sends.
    pub fn notifier(&self, topic: &str) -> Result<Notifier<ipc::Service>, TransportError> {
        let (full, service) = self.event_service(topic)?;
        service
            .notifier_builder()
            .create()
            .map_err(|e| TransportError::Port {
                port: "notifier",
                service: full,
                message: format!("{e:?}"),
            })
    }

    /// A listener on the event service beside `<prefix>/<topic>`, woken by its
    /// notifiers.
    pub fn listener(&self, topic: &str) -> Result<Listener<ipc::Service>, TransportError> {
        let (full, service) = self.event_service(topic)?;
        service
            .listener_builder()
            .create()
            .map_err(|e| TransportError::Port {
                port: "listener",
                service: full,
                message: format!("{e:?}"),
            })
    }

    /// Number of publishers currently attached to `<prefix>/<topic>` (0 once a
    /// publisher's process died and iceoryx2 cleaned it up). Not for use inside a cycle.
    pub fn publishers<T: Debug + ZeroCopySend + 'static>(
        &self,
        topic: &str,
    ) -> Result<usize, TransportError> {
        let (_, service) = self.service::<T>(topic)?;
        Ok(service.dynamic_config().number_of_publishers())
    }

    /// Removes the resources of dead nodes (crashed processes) on this host and returns
    /// how many were cleaned up; none while a half-created object is young enough to be
    /// in its creator's hands (the next call tries again). Not for use inside a cycle.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        if abandoned::repair(self.node.config()).young > 0 {
            return 0;
        }
        self.node.try_cleanup_dead_nodes().cleanups
    }
}
