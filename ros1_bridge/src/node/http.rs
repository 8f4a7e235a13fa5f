//! Just enough HTTP/1.x for XML-RPC: a POST client and a one-request-per-connection server,
//! with size limits and timeouts (the peers are untrusted).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// Largest request or response body accepted.
pub const MAX_BODY: usize = 16 << 20;
/// Largest header block accepted.
pub const MAX_HEAD: usize = 64 << 10;

/// An HTTP failure.
#[derive(Debug, thiserror::Error)]
pub enum HttpError {
    /// The URI is not `http://host:port[/path]`.
    #[error("bad URI `{0}`: expected http://HOST:PORT/")]
    BadUri(String),
    /// Connecting, reading or writing failed.
    #[error("{uri}: {source}")]
    Io {
        /// Peer.
        uri: String,
        /// Why.
        source: std::io::Error,
    },
    /// The peer spoke something else.
    #[error("{uri}: {message}")]
    Protocol {
        /// Peer.
        uri: String,
        /// What is wrong.
        message: String,
    },
}

/// `http://host:port/path` split into (host, port, path).
pub fn split_uri(uri: &str) -> Result<(String, u16, String), HttpError> {
    let bad = || HttpError::BadUri(uri.to_string());
    let rest = uri.strip_prefix("http://").ok_or_else(bad)?;
    let (hostport, path) = match rest.find('/') {
        Some(i) => (&rest[..i], rest[i..].to_string()),
        None => (rest, "/".to_string()),
    };
    let (host, port) = match hostport.rsplit_once(':') {
        Some((h, p)) => (h, p.parse::<u16>().map_err(|_| bad())?),
        None => (hostport, 80),
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        return Err(bad());
    }
    Ok((host.to_string(), port, path))
}

/// Resolves `host:port`.
pub fn resolve(host: &str, port: u16) -> std::io::Result<SocketAddr> {
    (host, port).to_socket_addrs()?.next().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("{host} has no address"),
        )
    })
}

/// The request or status line and the Content-Length of one HTTP message.
pub(crate) struct Head {
    pub(crate) first: String,
    pub(crate) content_length: Option<usize>,
}

/// Reads a header block (at most [`MAX_HEAD`] bytes); `None` when the peer closed first.
pub(crate) fn read_head(r: &mut impl BufRead) -> std::io::Result<Option<Head>> {
    let mut total = 0;
    let mut first = String::new();
    let mut content_length = None;
    let mut line = Vec::new();
    loop {
        line.clear();
        let n = r
            .take((MAX_HEAD + 1 - total) as u64)
            .read_until(b'\n', &mut line)?;
        if n == 0 {
            return if first.is_empty() && total == 0 {
                Ok(None)
            } else {
                Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    "connection closed inside the HTTP header",
                ))
            };
        }
        total += n;
        if total > MAX_HEAD {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("HTTP header longer than {MAX_HEAD} bytes"),
            ));
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim_end_matches(['\r', '\n']);
        if first.is_empty() {
            if text.is_empty() {
                continue;
            }
            first = text.to_string();
            continue;
        }
        if text.is_empty() {
            return Ok(Some(Head {
                first,
                content_length,
            }));
        }
        if let Some((k, v)) = text.split_once(':')
            && k.trim().eq_ignore_ascii_case("content-length")
        {
            let n: usize = v.trim().parse().map_err(|_| {
                std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("bad Content-Length {:?}", v.trim()),
                )
            })?;
            content_length = Some(n);
        }
    }
}

/// Reads a body of `len` bytes (or up to the end when `None`), at most [`MAX_BODY`].
pub(crate) fn read_body(r: &mut impl Read, len: Option<usize>) -> std::io::Result<String> {
    let mut body = Vec::new();
    match len {
        Some(n) if n > MAX_BODY => {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("body of {n} bytes is over the {MAX_BODY}-byte limit"),
            ));
        }
        Some(n) => {
            // Grow with the data: a Content-Length alone must not allocate the limit.
            body.reserve(n.min(64 << 10));
            let got = r.take(n as u64).read_to_end(&mut body)?;
            if got < n {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("connection closed after {got} of {n} body bytes"),
                ));
            }
        }
        None => {
            r.take(MAX_BODY as u64 + 1).read_to_end(&mut body)?;
            if body.len() > MAX_BODY {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    "body over the size limit",
                ));
            }
        }
    }
    String::from_utf8(body)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "body is not UTF-8"))
}

/// POSTs `body` (text/xml) to `uri` and returns the response body.
pub fn post(uri: &str, body: &str, timeout: Duration) -> Result<String, HttpError> {
    let (host, port, path) = split_uri(uri)?;
    let io = |source| HttpError::Io {
        uri: uri.to_string(),
        source,
    };
    let addr = resolve(&host, port).map_err(io)?;
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(io)?;
    s.set_read_timeout(Some(timeout)).map_err(io)?;
    s.set_write_timeout(Some(timeout)).map_err(io)?;
    let req = format!(
        "POST {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUser-Agent: umbrella-ros1\r\n\
         Content-Type: text/xml\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(req.as_bytes()).map_err(io)?;
    s.write_all(body.as_bytes()).map_err(io)?;
    let mut r = BufReader::new(s);
    let head = read_head(&mut r)
        .map_err(io)?
        .ok_or_else(|| HttpError::Protocol {
            uri: uri.to_string(),
            message: "connection closed without a response".into(),
        })?;
    let status = head.first.split_whitespace().nth(1).unwrap_or("");
    if status != "200" {
        return Err(HttpError::Protocol {
            uri: uri.to_string(),
            message: format!("HTTP status line {:?}", head.first),
        });
    }
    read_body(&mut r, head.content_length).map_err(io)
}

/// Serves one request on `stream`: reads a POST, answers `handler(body)` as text/xml, closes.
pub fn serve_one(
    stream: TcpStream,
    handler: &dyn Fn(&str) -> String,
) -> Result<(), std::io::Error> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    stream.set_write_timeout(Some(Duration::from_secs(10)))?;
    let mut w = stream.try_clone()?;
    let mut r = BufReader::new(stream);
    let Some(head) = read_head(&mut r)? else {
        return Ok(());
    };
    let respond = |w: &mut TcpStream, status: &str, body: &str| {
        let resp = format!(
            "HTTP/1.1 {status}\r\nServer: umbrella-ros1\r\nContent-Type: text/xml\r\n\
             Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        w.write_all(resp.as_bytes())
    };
    if !head.first.starts_with("POST ") {
        return respond(&mut w, "405 Method Not Allowed", "");
    }
    let body = match read_body(&mut r, Some(head.content_length.unwrap_or(0))) {
        Ok(b) => b,
        Err(e) => {
            let _ = respond(&mut w, "400 Bad Request", "");
            return Err(e);
        }
    };
    let reply = handler(&body);
    respond(&mut w, "200 OK", &reply)
}

/// Binds `host:0` (any free port).
pub fn bind(host: &str) -> std::io::Result<TcpListener> {
    TcpListener::bind((host, 0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_uris() {
        assert_eq!(
            split_uri("http://localhost:11311/").unwrap(),
            ("localhost".into(), 11311, "/".into())
        );
        assert_eq!(
            split_uri("http://10.0.0.2:40/RPC2").unwrap(),
            ("10.0.0.2".into(), 40, "/RPC2".into())
        );
        assert!(split_uri("rosrpc://h:1").is_err());
        assert!(split_uri("http://h:port/").is_err());
        assert!(split_uri("http://:1/").is_err());
    }

    #[test]
    fn post_and_serve_round_trip_and_limits() {
        let l = bind("127.0.0.1").unwrap();
        let addr = l.local_addr().unwrap();
        let t = std::thread::spawn(move || {
            for _ in 0..2 {
                let (s, _) = l.accept().unwrap();
                let _ = serve_one(s, &|b| format!("echo:{b}"));
            }
        });
        let uri = format!("http://127.0.0.1:{}/", addr.port());
        assert_eq!(post(&uri, "hi", Duration::from_secs(5)).unwrap(), "echo:hi");
        // A header that claims an absurd body is refused, and the server survives.
        let mut s = TcpStream::connect(addr).unwrap();
        s.write_all(b"POST / HTTP/1.1\r\nContent-Length: 999999999999\r\n\r\n")
            .unwrap();
        let mut resp = String::new();
        let _ = s.read_to_string(&mut resp);
        assert!(resp.starts_with("HTTP/1.1 400"), "{resp}");
        t.join().unwrap();
    }
}
