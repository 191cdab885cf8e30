//! The endpoints a link reads and writes: a UDP socket (`udpin`, `udpout`, `udpbcast`)
//! or a serial port, one handle for each of the link's threads.

use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

/// How long the receive thread may block in one read before it checks for shutdown.
pub(super) const RX_WAKE: Duration = Duration::from_millis(100);

/// Where frames go to and come from, as one thread holds it: the receive and the send
/// thread each own one (see [`Transport::try_clone`]).
pub(super) enum Transport {
    /// A UDP socket of the link's own: each datagram is framed by
    /// [`DatagramFrames`](super::DatagramFrames), so every broken frame is counted.
    Udp(Arc<UdpTransport>),
    /// A serial port of the link's own, with the receive thread's read timeout: the byte
    /// stream is framed by [`StreamFrames`](super::StreamFrames), so every broken frame is
    /// counted.
    Serial(serialport::TTYPort),
}

impl Transport {
    /// Opens `serial:DEVICE:BAUD` (8N1, no flow control, exclusive) or a UDP endpoint
    /// (see [`UdpTransport::open`]).
    pub(super) fn open(endpoint: &str) -> io::Result<Self> {
        if !endpoint.starts_with("serial:") {
            return UdpTransport::open(endpoint).map(|udp| Self::Udp(Arc::new(udp)));
        }
        let (device, baud) = serial_device(endpoint).ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "expected serial:DEVICE:BAUD with a baud rate > 0",
            )
        })?;
        let port = serialport::new(device, baud)
            .timeout(RX_WAKE)
            .open_native()?;
        Ok(Self::Serial(port))
    }

    /// The same transport for the other thread: the same socket, or a duplicate of the
    /// serial port's descriptor (one reads, the other writes).
    pub(super) fn try_clone(&self) -> io::Result<Self> {
        Ok(match self {
            Self::Udp(udp) => Self::Udp(udp.clone()),
            Self::Serial(port) => Self::Serial(port.try_clone_native()?),
        })
    }
}

/// The device and baud rate of `serial:DEVICE:BAUD` (None for anything else, a baud
/// rate of 0 or one that is not a number).
pub(super) fn serial_device(endpoint: &str) -> Option<(&str, u32)> {
    let (device, baud) = endpoint.strip_prefix("serial:")?.rsplit_once(':')?;
    let baud = baud.parse().ok().filter(|&baud| baud > 0)?;
    (!device.is_empty()).then_some((device, baud))
}

/// The UDP side of a [`Transport`].
pub(super) struct UdpTransport {
    pub(super) socket: UdpSocket,
    /// Where frames go: the vehicle's address (`udpout`, `udpbcast`), or for `udpin`
    /// the sender of the last datagram that held a message accepted from the vehicle
    /// (None before the first). Taken by the sender for each frame and by the receive
    /// thread only when the vehicle's address changes.
    pub(super) peer: Mutex<Option<SocketAddr>>,
    /// `udpin`: the peer is learned from what is received.
    pub(super) learns_peer: bool,
}

impl UdpTransport {
    /// Binds the socket of `udpin:ADDR:PORT` (listen there), `udpout:HOST:PORT` or
    /// `udpbcast:ADDR:PORT` (an ephemeral port, sending there), with the receive
    /// thread's read timeout.
    fn open(endpoint: &str) -> io::Result<Self> {
        let (scheme, address) = endpoint.split_once(':').unwrap_or(("", endpoint));
        let address = address.to_socket_addrs()?.next().ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::InvalidInput,
                "the address resolves to nothing",
            )
        })?;
        let any: SocketAddr = if address.is_ipv6() {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        } else {
            (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
        };
        let learns_peer = scheme == "udpin";
        let socket = UdpSocket::bind(if learns_peer { address } else { any })?;
        socket.set_read_timeout(Some(RX_WAKE))?;
        if scheme == "udpbcast" {
            socket.set_broadcast(true)?;
        }
        Ok(Self {
            socket,
            peer: Mutex::new((!learns_peer).then_some(address)),
            learns_peer,
        })
    }

    fn peer(&self) -> Option<SocketAddr> {
        *self.peer.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Sends one datagram to the peer: Ok(false) when there is none yet.
    pub(super) fn send(&self, datagram: &[u8]) -> io::Result<bool> {
        let Some(peer) = self.peer() else {
            return Ok(false);
        };
        self.socket.send_to(datagram, peer).map(|_| true)
    }
}
