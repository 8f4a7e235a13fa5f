//! UDP multicast provider: sockets only; framing is in `packet`/`fragments`.

use crate::url::UdpmConfig;
use socket2::{Domain, Protocol, Socket, Type};
use std::io;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};
use std::time::Duration;

/// Receive buffer: the largest datagram plus one byte to detect truncation.
const RECV_BUF: usize = 65_536;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Unset,
    NonBlocking,
    Blocking(Duration),
}

#[derive(Debug)]
pub(crate) struct Udpm {
    send: UdpSocket,
    recv: UdpSocket,
    dest: SocketAddrV4,
    buf: Vec<u8>,
    mode: Mode,
}

/// What went wrong, with the operation that failed.
pub(crate) struct SockError {
    pub op: &'static str,
    pub source: io::Error,
}

fn ctx<T>(op: &'static str, r: io::Result<T>) -> Result<T, SockError> {
    r.map_err(|source| SockError { op, source })
}

impl Udpm {
    pub(crate) fn open(cfg: &UdpmConfig) -> Result<Udpm, SockError> {
        let recv = ctx(
            "socket",
            Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)),
        )?;
        ctx("SO_REUSEADDR", recv.set_reuse_address(true))?;
        #[cfg(all(
            unix,
            not(any(target_os = "solaris", target_os = "illumos", target_os = "cygwin"))
        ))]
        ctx("SO_REUSEPORT", recv.set_reuse_port(true))?;
        if let Some(size) = cfg.recv_buf_size {
            ctx("SO_RCVBUF", recv.set_recv_buffer_size(size))?;
        }
        let bind = SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, cfg.port);
        ctx("bind", recv.bind(&bind.into()))?;
        ctx(
            "IP_ADD_MEMBERSHIP",
            recv.join_multicast_v4(&cfg.group, &Ipv4Addr::UNSPECIFIED),
        )?;
        ctx("IP_MULTICAST_LOOP", recv.set_multicast_loop_v4(true))?;

        let send = ctx(
            "socket",
            Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)),
        )?;
        ctx("IP_MULTICAST_TTL", send.set_multicast_ttl_v4(cfg.ttl))?;
        ctx("IP_MULTICAST_LOOP", send.set_multicast_loop_v4(true))?;
        ctx(
            "bind",
            send.bind(&SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, 0).into()),
        )?;
        Ok(Udpm {
            send: send.into(),
            recv: recv.into(),
            dest: SocketAddrV4::new(cfg.group, cfg.port),
            buf: vec![0u8; RECV_BUF],
            mode: Mode::Unset,
        })
    }

    pub(crate) fn send(&self, datagram: &[u8]) -> io::Result<()> {
        let n = self.send.send_to(datagram, self.dest)?;
        if n != datagram.len() {
            return Err(io::Error::new(
                io::ErrorKind::WriteZero,
                format!("sent {n} of {} bytes", datagram.len()),
            ));
        }
        Ok(())
    }

    fn set_mode(&mut self, m: Mode) -> io::Result<()> {
        if self.mode == m {
            return Ok(());
        }
        match m {
            Mode::NonBlocking => self.recv.set_nonblocking(true)?,
            Mode::Blocking(d) => {
                if !matches!(self.mode, Mode::Blocking(_)) {
                    self.recv.set_nonblocking(false)?;
                }
                self.recv.set_read_timeout(Some(d))?;
            }
            Mode::Unset => {}
        }
        self.mode = m;
        Ok(())
    }

    /// Read one datagram, waiting at most `wait` (zero: do not block).
    /// Returns the datagram (`None` on timeout) and whether it was truncated.
    pub(crate) fn recv(&mut self, wait: Duration) -> io::Result<Option<(&[u8], SocketAddr, bool)>> {
        // Read timeouts below a millisecond are rounded up by the kernel
        // anyway; zero means "no timeout" to setsockopt, so poll instead.
        let m = if wait < Duration::from_micros(500) {
            Mode::NonBlocking
        } else {
            Mode::Blocking(wait)
        };
        self.set_mode(m)?;
        match self.recv.recv_from(&mut self.buf) {
            Ok((n, from)) => {
                let truncated = n >= RECV_BUF;
                Ok(Some((&self.buf[..n.min(RECV_BUF)], from, truncated)))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }
}
