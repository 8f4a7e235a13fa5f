//! The live view's front door: one TCP listener that admits both generations of the Foxglove
//! WebSocket protocol.
//!
//! The foxglove SDK's server negotiates only `foxglove.sdk.v1` and `foxglove.sdk.v1.1`, and
//! answers HTTP 400 to a client that offers neither. The original protocol's clients (the
//! official `@foxglove/ws-protocol` client, Lichtblick, older Foxglove Studio releases) offer
//! only `foxglove.websocket.v1`, whose messages are those of `foxglove.sdk.v1` (channel
//! advertisements with inline schemas) under the older name. So the front reads each
//! connection's HTTP upgrade request; where the client offered the old name and no SDK one, it
//! asks the SDK's server (listening on a loopback port of its own) for `foxglove.sdk.v1` and
//! answers the client with the name it offered. Every other request goes through unchanged.
//! After the handshake the front copies bytes both ways, untouched: the frames, their masks and
//! the `Sec-WebSocket-Accept` key do not depend on the subprotocol's name.

use std::io::{self, Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// The original protocol's subprotocol name, which the SDK's server does not negotiate.
pub(crate) const LEGACY_SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The SDK's name for the same messages (inline schemas).
const SDK_V1: &str = "foxglove.sdk.v1";
/// The SDK's subprotocols: a client offering one of them is passed through as it is.
const SDK_SUBPROTOCOLS: [&str; 2] = [SDK_V1, "foxglove.sdk.v1.1"];
/// The longest HTTP head (request or response) the front reads; a longer one is dropped.
const MAX_HEAD: usize = 16 * 1024;
/// How long a client may take to send its whole upgrade request (and the server its answer).
const HEAD_DEADLINE: Duration = Duration::from_secs(10);
/// Connections served at once; more are closed at once (network input is untrusted).
const MAX_CONNECTIONS: usize = 64;

/// What a client's upgrade request offers, as far as the front is concerned.
#[derive(Debug, PartialEq, Eq)]
enum Offer {
    /// One of the SDK's subprotocols: pass the request through.
    Sdk,
    /// Only the original protocol's name: ask the SDK for `foxglove.sdk.v1` instead.
    Legacy,
    /// Neither (the SDK's server will refuse it): pass it through.
    Other,
}

/// The value of a header line if it is a `Sec-WebSocket-Protocol` header (names are
/// case-insensitive).
fn protocol_header(line: &str) -> Option<&str> {
    line.split_once(':')
        .filter(|(name, _)| name.trim().eq_ignore_ascii_case("sec-websocket-protocol"))
        .map(|(_, values)| values)
}

/// The values of every `Sec-WebSocket-Protocol` header of an HTTP head (a header may list
/// several values, comma-separated).
fn subprotocol_values(head: &str) -> impl Iterator<Item = &str> {
    head.split("\r\n")
        .skip(1)
        .filter_map(protocol_header)
        .flat_map(|values| values.split(','))
        .map(str::trim)
}

/// Classifies an upgrade request by the subprotocols it offers.
fn offer(head: &str) -> Offer {
    let offered: Vec<&str> = subprotocol_values(head).collect();
    if offered.iter().any(|v| SDK_SUBPROTOCOLS.contains(v)) {
        Offer::Sdk
    } else if offered.contains(&LEGACY_SUBPROTOCOL) {
        Offer::Legacy
    } else {
        Offer::Other
    }
}

/// `head` with every `Sec-WebSocket-Protocol` header replaced by one line with `value`.
fn with_subprotocol(head: &str, value: &str) -> String {
    let mut lines: Vec<String> = Vec::new();
    let mut replaced = false;
    for (i, line) in head.trim_end_matches("\r\n").split("\r\n").enumerate() {
        let is_protocol = i > 0 && protocol_header(line).is_some();
        if !is_protocol {
            lines.push(line.to_string());
        } else if !replaced {
            lines.push(format!("Sec-WebSocket-Protocol: {value}"));
            replaced = true;
        }
    }
    let mut out = lines.join("\r\n");
    out.push_str("\r\n\r\n");
    out
}

/// Reads an HTTP head through its blank line, within `deadline`. Gives the head and the bytes
/// that arrived after it (the first frames may share a segment with the head).
fn read_head(stream: &mut TcpStream, deadline: Instant) -> io::Result<(String, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            let head = String::from_utf8(buf).map_err(|_| {
                io::Error::new(io::ErrorKind::InvalidData, "HTTP head is not UTF-8")
            })?;
            return Ok((head, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("HTTP head longer than {MAX_HEAD} bytes"),
            ));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "HTTP head not complete in time",
            ));
        }
        stream.set_read_timeout(Some(left))?;
        match stream.read(&mut chunk)? {
            0 => {
                return Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "connection closed inside the HTTP head",
                ));
            }
            n => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

/// Serves one client connection: the handshake (translated where needed), then a byte pipe to
/// the SDK's server until either side closes.
fn serve(mut client: TcpStream, backend: SocketAddr) -> io::Result<()> {
    client.set_nodelay(true)?;
    let deadline = Instant::now() + HEAD_DEADLINE;
    let (request, early) = read_head(&mut client, deadline)?;
    let legacy = offer(&request) == Offer::Legacy;
    let request = if legacy {
        with_subprotocol(&request, SDK_V1)
    } else {
        request
    };
    let mut server = TcpStream::connect_timeout(&backend, HEAD_DEADLINE)?;
    server.set_nodelay(true)?;
    server.write_all(request.as_bytes())?;
    server.write_all(&early)?;
    let (response, first_frames) = read_head(&mut server, deadline)?;
    let switched = response.starts_with("HTTP/1.1 101");
    let response = if legacy && switched {
        with_subprotocol(&response, LEGACY_SUBPROTOCOL)
    } else {
        response
    };
    client.write_all(response.as_bytes())?;
    client.write_all(&first_frames)?;
    client.set_read_timeout(None)?;
    server.set_read_timeout(None)?;

    let (mut from_client, mut to_server) = (client.try_clone()?, server.try_clone()?);
    let upstream = thread::spawn(move || {
        let _ = io::copy(&mut from_client, &mut to_server);
        // The client is done sending; the server may still close the connection properly.
        let _ = to_server.shutdown(Shutdown::Write);
    });
    let _ = io::copy(&mut server, &mut client);
    // The server closed (the run ended): close the client's side too, which also ends the
    // upstream copy if the client never closes.
    let _ = client.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    let _ = upstream.join();
    Ok(())
}

/// An address that reaches a listener bound to `addr` from this machine.
fn reachable(addr: SocketAddr) -> SocketAddr {
    match addr.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => (Ipv4Addr::LOCALHOST, addr.port()).into(),
        IpAddr::V6(ip) if ip.is_unspecified() => (Ipv6Addr::LOCALHOST, addr.port()).into(),
        _ => addr,
    }
}

/// The listener in front of the SDK's server; see the module doc. Stopped by [`Front::close`].
pub(crate) struct Front {
    local: SocketAddr,
    stop: Arc<AtomicBool>,
    acceptor: Option<JoinHandle<()>>,
    connections: Arc<Mutex<Vec<JoinHandle<()>>>>,
}

impl Front {
    /// Listens on `host:port` (port 0 picks a free one) and serves every connection through
    /// the SDK's server at `backend`.
    pub(crate) fn bind(host: &str, port: u16, backend: SocketAddr) -> io::Result<Front> {
        let listener = TcpListener::bind((host, port))?;
        let local = listener.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let connections: Arc<Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let acceptor = {
            let (stop, connections) = (stop.clone(), connections.clone());
            thread::Builder::new()
                .name("live-view-front".into())
                .spawn(move || {
                    for stream in listener.incoming() {
                        if stop.load(Ordering::SeqCst) {
                            break;
                        }
                        let Ok(stream) = stream else {
                            // Out of descriptors, say: wait a little instead of spinning.
                            thread::sleep(Duration::from_millis(20));
                            continue;
                        };
                        let mut open = connections.lock().unwrap_or_else(|e| e.into_inner());
                        open.retain(|c| !c.is_finished());
                        if open.len() >= MAX_CONNECTIONS {
                            continue; // dropping the stream closes it
                        }
                        if let Ok(handle) = thread::Builder::new()
                            .name("live-view-client".into())
                            .spawn(move || {
                                // A client that breaks off or sends garbage loses only its own
                                // connection.
                                let _ = serve(stream, backend);
                            })
                        {
                            open.push(handle);
                        }
                    }
                })?
        };
        Ok(Front {
            local,
            stop,
            acceptor: Some(acceptor),
            connections,
        })
    }

    /// The port clients connect to.
    pub(crate) fn port(&self) -> u16 {
        self.local.port()
    }

    /// Stops accepting, then waits up to `drain` for the open connections to finish passing
    /// on what the SDK's server sent before it closed them.
    pub(crate) fn close(mut self, drain: Duration) {
        self.stop.store(true, Ordering::SeqCst);
        // Wakes the acceptor, which then sees the flag.
        let _ = TcpStream::connect_timeout(&reachable(self.local), Duration::from_secs(1));
        if let Some(acceptor) = self.acceptor.take() {
            let _ = acceptor.join();
        }
        let end = Instant::now() + drain;
        let open = std::mem::take(&mut *self.connections.lock().unwrap_or_else(|e| e.into_inner()));
        for connection in open {
            while !connection.is_finished() && Instant::now() < end {
                thread::sleep(Duration::from_millis(10));
            }
            if connection.is_finished() {
                let _ = connection.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LEGACY_REQUEST: &str = "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\n\
        Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\
        Sec-WebSocket-Version: 13\r\nsec-websocket-protocol: foxglove.websocket.v1\r\n\r\n";

    #[test]
    fn requests_are_classified_by_the_subprotocols_they_offer() {
        assert_eq!(offer(LEGACY_REQUEST), Offer::Legacy);
        let both = LEGACY_REQUEST.replace(
            "foxglove.websocket.v1",
            "foxglove.websocket.v1, foxglove.sdk.v1.1",
        );
        assert_eq!(offer(&both), Offer::Sdk);
        // Two headers, the SDK's name in the second; names are case-insensitive.
        let two = LEGACY_REQUEST.replace(
            "\r\n\r\n",
            "\r\nSEC-WEBSOCKET-PROTOCOL: foxglove.sdk.v1\r\n\r\n",
        );
        assert_eq!(offer(&two), Offer::Sdk);
        assert_eq!(
            offer(&LEGACY_REQUEST.replace("websocket.v1", "ws.v9")),
            Offer::Other
        );
        // A prefix is not the name.
        assert_eq!(offer(&LEGACY_REQUEST.replace("v1", "v10")), Offer::Other);
        // The request line is not a header.
        assert_eq!(
            offer("GET /sec-websocket-protocol: foxglove.sdk.v1 HTTP/1.1\r\n\r\n"),
            Offer::Other
        );
    }

    #[test]
    fn the_subprotocol_header_is_replaced_once_and_the_rest_kept() {
        let two = LEGACY_REQUEST.replace(
            "\r\n\r\n",
            "\r\nSec-WebSocket-Protocol: other.v1\r\nX-Last: 1\r\n\r\n",
        );
        let out = with_subprotocol(&two, SDK_V1);
        assert!(out.ends_with("X-Last: 1\r\n\r\n"), "{out}");
        assert_eq!(subprotocol_values(&out).collect::<Vec<_>>(), [SDK_V1]);
        assert_eq!(
            out.lines().count(),
            two.lines().count() - 1,
            "one protocol line less: {out}"
        );
        assert!(out.starts_with("GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\n"));
        assert!(out.contains("Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"));
    }

    /// A stand-in for the SDK's server: records the request head it got, answers 101 with the
    /// protocol it was asked for and a first frame in the same segment, then echoes.
    fn fake_backend() -> (SocketAddr, std::sync::mpsc::Receiver<String>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        thread::spawn(move || {
            for stream in listener.incoming() {
                let mut s = stream.unwrap();
                let tx = tx.clone();
                thread::spawn(move || {
                    let deadline = Instant::now() + Duration::from_secs(5);
                    let (head, _) = read_head(&mut s, deadline).unwrap();
                    let asked: Vec<String> =
                        subprotocol_values(&head).map(str::to_string).collect();
                    tx.send(head).unwrap();
                    let reply = format!(
                        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\n\
                         sec-websocket-protocol: {}\r\n\r\nFIRST",
                        asked.join(", ")
                    );
                    s.write_all(reply.as_bytes()).unwrap();
                    s.set_read_timeout(None).unwrap();
                    let _ = io::copy(&mut s.try_clone().unwrap(), &mut s);
                });
            }
        });
        (addr, rx)
    }

    fn handshake(port: u16, request: &str) -> (String, Vec<u8>, TcpStream) {
        let mut c = TcpStream::connect(("127.0.0.1", port)).unwrap();
        c.write_all(request.as_bytes()).unwrap();
        let (head, rest) = read_head(&mut c, Instant::now() + Duration::from_secs(5)).unwrap();
        (head, rest, c)
    }

    #[test]
    fn a_legacy_client_is_served_as_sdk_v1_and_answered_with_its_own_name() {
        let (backend, seen) = fake_backend();
        let front = Front::bind("127.0.0.1", 0, backend).unwrap();
        let (head, mut rest, mut c) = handshake(front.port(), LEGACY_REQUEST);
        let asked = seen.recv().unwrap();
        assert_eq!(subprotocol_values(&asked).collect::<Vec<_>>(), [SDK_V1]);
        assert_eq!(
            subprotocol_values(&head).collect::<Vec<_>>(),
            [LEGACY_SUBPROTOCOL]
        );
        // The bytes after the head, and everything after the handshake, go through as they are.
        while rest.len() < 5 {
            let mut b = [0u8; 16];
            let n = c.read(&mut b).unwrap();
            rest.extend_from_slice(&b[..n]);
        }
        assert_eq!(rest, b"FIRST");
        c.write_all(b"\x81\x85ping!").unwrap();
        let mut echo = [0u8; 7];
        c.read_exact(&mut echo).unwrap();
        assert_eq!(&echo, b"\x81\x85ping!");
        drop(c);
        front.close(Duration::from_secs(2));
    }

    #[test]
    fn sdk_clients_pass_through_and_garbage_costs_only_its_own_connection() {
        let (backend, seen) = fake_backend();
        let front = Front::bind("127.0.0.1", 0, backend).unwrap();
        // A client that sends no blank line and closes, and one that sends binary garbage.
        let mut bad = TcpStream::connect(("127.0.0.1", front.port())).unwrap();
        bad.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n").unwrap();
        drop(bad);
        let mut worse = TcpStream::connect(("127.0.0.1", front.port())).unwrap();
        // The front may close it before all is written.
        let _ = worse.write_all(&[0xff; 20_000]);
        let sdk = LEGACY_REQUEST.replace(LEGACY_SUBPROTOCOL, "foxglove.sdk.v1.1, foxglove.sdk.v1");
        let (head, _, c) = handshake(front.port(), &sdk);
        let asked = seen.recv().unwrap();
        assert_eq!(asked, sdk, "passed through byte for byte");
        assert_eq!(
            subprotocol_values(&head).collect::<Vec<_>>(),
            ["foxglove.sdk.v1.1", "foxglove.sdk.v1"]
        );
        drop(c);
        front.close(Duration::from_secs(2));
    }
}
