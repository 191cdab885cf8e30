//! A doorbell one thread rings and another waits on: a Linux `eventfd`, so that the
//! waiter can wait on it together with other file descriptors (an iceoryx2 listener's
//! socket) in one [`wait_readable`]. Ringing and taking are one system call each,
//! never block and never allocate.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::time::Duration;

/// An `eventfd` counter: [`Doorbell::ring`] adds one, [`Doorbell::take`] reads and
/// clears it.
#[derive(Debug)]
pub struct Doorbell {
    fd: OwnedFd,
}

impl Doorbell {
    /// A doorbell not rung yet.
    pub fn new() -> std::io::Result<Self> {
        // SAFETY: eventfd takes an initial value and flags only.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: `fd` is a new descriptor that nothing else owns.
        Ok(Self {
            fd: unsafe { OwnedFd::from_raw_fd(fd) },
        })
    }

    /// Rings it (wakes a thread waiting on it). Never blocks: the counter only
    /// saturates after 2^64 - 2 rings not taken.
    pub fn ring(&self) {
        let one = 1u64;
        // SAFETY: writes 8 bytes from a valid u64 to an eventfd this value owns.
        let _ = unsafe {
            libc::write(
                self.fd.as_raw_fd(),
                (&one as *const u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
    }

    /// Whether it was rung since the last take; clears it.
    pub fn take(&self) -> bool {
        let mut count = 0u64;
        // SAFETY: reads 8 bytes into a valid u64 from an eventfd this value owns; a
        // doorbell not rung fails with EAGAIN (non-blocking) and leaves `count` 0.
        let n = unsafe {
            libc::read(
                self.fd.as_raw_fd(),
                (&mut count as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        n == std::mem::size_of::<u64>() as isize && count > 0
    }

    /// Its descriptor, to wait on with [`wait_readable`].
    pub fn fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

/// Blocks until one of `fds` is readable or `timeout` has passed (`ppoll`); true if
/// one is readable. A signal ends the wait early (false), as a timeout does.
pub fn wait_readable<const N: usize>(fds: &[RawFd; N], timeout: Duration) -> bool {
    let mut polled = fds.map(|fd| libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    });
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: `polled` is a valid array of N pollfds and `ts` a valid timespec; no
    // signal mask is passed.
    let r = unsafe {
        libc::ppoll(
            polled.as_mut_ptr(),
            N as libc::nfds_t,
            &ts,
            std::ptr::null(),
        )
    };
    r > 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ring_is_taken_once_and_wakes_a_waiter() {
        let bell = Doorbell::new().unwrap();
        assert!(!bell.take(), "not rung yet");
        assert!(!wait_readable(&[bell.fd()], Duration::ZERO));
        bell.ring();
        bell.ring();
        assert!(wait_readable(&[bell.fd()], Duration::from_secs(10)));
        assert!(bell.take(), "rung twice, taken once");
        assert!(!bell.take());
    }

    #[test]
    fn a_ring_from_another_thread_ends_a_long_wait() {
        let bell = std::sync::Arc::new(Doorbell::new().unwrap());
        let ringer = {
            let bell = bell.clone();
            std::thread::spawn(move || bell.ring())
        };
        // A watchdog, not a timing: the ring ends the wait long before it.
        assert!(wait_readable(&[bell.fd()], Duration::from_secs(30)));
        ringer.join().unwrap();
        assert!(bell.take());
    }
}
