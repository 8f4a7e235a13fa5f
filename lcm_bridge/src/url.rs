//! LCM provider URLs.
//!
//! - `udpm://GROUP:PORT?ttl=N&recv_buf_size=BYTES` — UDP multicast, as the
//!   official library. Defaults: group `239.255.76.67`, port `7667`, ttl 0
//!   (packets stay on this host). `udpm://` alone takes all defaults.
//!   Extra option `max_message_size=BYTES` bounds reassembly.
//! - `memq://` — in-process queue private to one [`crate::Lcm`] (official
//!   semantics); `memq://NAME` — an extension: a process-wide bus shared by
//!   every instance opened with the same `NAME`, for tests that connect
//!   several components without the network.
//!
//! An empty URL means `$LCM_DEFAULT_URL`, else [`DEFAULT_URL`].

use crate::fragments::ReassemblyLimits;
use std::net::Ipv4Addr;

/// The official default URL.
pub const DEFAULT_URL: &str = "udpm://239.255.76.67:7667?ttl=0";
/// Environment variable that overrides the default URL.
pub const ENV_DEFAULT_URL: &str = "LCM_DEFAULT_URL";

/// A URL that could not be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    /// No `provider://`.
    #[error("LCM URL {url:?} has no `provider://` prefix")]
    NoProvider {
        /// The URL.
        url: String,
    },
    /// Provider other than udpm / memq.
    #[error("LCM URL {url:?}: provider {provider:?} is not supported (use udpm:// or memq://)")]
    UnsupportedProvider {
        /// The URL.
        url: String,
        /// The provider.
        provider: String,
    },
    /// Address part unparsable or not multicast.
    #[error("LCM URL {url:?}: bad address {addr:?}: {why}")]
    BadAddress {
        /// The URL.
        url: String,
        /// The address part.
        addr: String,
        /// Why.
        why: &'static str,
    },
    /// Option unknown or value unparsable.
    #[error("LCM URL {url:?}: bad option {option:?}: {why}")]
    BadOption {
        /// The URL.
        url: String,
        /// The `key=value` text.
        option: String,
        /// Why.
        why: &'static str,
    },
}

/// The URL actually used for `url`: itself unless empty, else
/// `$LCM_DEFAULT_URL` unless empty, else [`DEFAULT_URL`].
pub fn resolve_url(url: &str) -> String {
    resolve_url_with(url, std::env::var(ENV_DEFAULT_URL).ok().as_deref())
}

/// [`resolve_url`] with the environment value given explicitly.
pub fn resolve_url_with(url: &str, env: Option<&str>) -> String {
    if !url.trim().is_empty() {
        return url.trim().to_string();
    }
    match env {
        Some(e) if !e.trim().is_empty() => e.trim().to_string(),
        _ => DEFAULT_URL.to_string(),
    }
}

/// Settings of the UDP multicast provider.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UdpmConfig {
    /// Multicast group.
    pub group: Ipv4Addr,
    /// UDP port.
    pub port: u16,
    /// Multicast TTL (0: this host only).
    pub ttl: u32,
    /// SO_RCVBUF to request (the kernel may cap it at `net.core.rmem_max`).
    pub recv_buf_size: Option<usize>,
    /// Fragment reassembly bounds.
    pub limits: ReassemblyLimits,
}

impl Default for UdpmConfig {
    fn default() -> Self {
        UdpmConfig {
            group: Ipv4Addr::new(239, 255, 76, 67),
            port: 7667,
            ttl: 0,
            recv_buf_size: None,
            limits: ReassemblyLimits::default(),
        }
    }
}

/// A parsed provider URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ProviderUrl {
    /// `udpm://`.
    Udpm(UdpmConfig),
    /// `memq://` (private) or `memq://NAME` (shared in-process bus).
    Memq {
        /// Bus name; `None` for a private queue.
        name: Option<String>,
    },
}

impl ProviderUrl {
    /// Parse `url`; an empty string resolves `$LCM_DEFAULT_URL` or the default.
    pub fn parse(url: &str) -> Result<ProviderUrl, UrlError> {
        Self::parse_explicit(&resolve_url(url))
    }

    fn parse_explicit(url: &str) -> Result<ProviderUrl, UrlError> {
        let Some((provider, rest)) = url.split_once("://") else {
            return Err(UrlError::NoProvider { url: url.into() });
        };
        let (addr, query) = rest.split_once('?').unwrap_or((rest, ""));
        match provider {
            "memq" => {
                if !query.is_empty() {
                    return Err(UrlError::BadOption {
                        url: url.into(),
                        option: query.into(),
                        why: "memq takes no options",
                    });
                }
                Ok(ProviderUrl::Memq {
                    name: (!addr.is_empty()).then(|| addr.to_string()),
                })
            }
            "udpm" => {
                let mut cfg = UdpmConfig::default();
                if !addr.is_empty() {
                    let bad = |why| UrlError::BadAddress {
                        url: url.into(),
                        addr: addr.into(),
                        why,
                    };
                    let (host, port) = match addr.rsplit_once(':') {
                        Some((h, p)) => (h, Some(p)),
                        None => (addr, None),
                    };
                    cfg.group = host.parse().map_err(|_| bad("not an IPv4 address"))?;
                    if !cfg.group.is_multicast() {
                        return Err(bad("not a multicast address (224.0.0.0/4)"));
                    }
                    if let Some(p) = port {
                        cfg.port = p.parse().map_err(|_| bad("bad port"))?;
                    }
                }
                for opt in query.split('&').filter(|o| !o.is_empty()) {
                    let bad = |why| UrlError::BadOption {
                        url: url.into(),
                        option: opt.into(),
                        why,
                    };
                    let (k, v) = opt
                        .split_once('=')
                        .ok_or_else(|| bad("expected key=value"))?;
                    match k {
                        "ttl" => {
                            cfg.ttl = v
                                .parse()
                                .ok()
                                .filter(|t| *t <= 255)
                                .ok_or_else(|| bad("ttl must be 0..=255"))?
                        }
                        "recv_buf_size" => {
                            cfg.recv_buf_size =
                                Some(v.parse().map_err(|_| bad("not a byte count"))?)
                        }
                        "max_message_size" => {
                            cfg.limits.max_message_size =
                                v.parse().map_err(|_| bad("not a byte count"))?;
                            cfg.limits.max_pending_bytes = cfg
                                .limits
                                .max_pending_bytes
                                .max(cfg.limits.max_message_size);
                        }
                        _ => {
                            return Err(bad(
                                "unknown option (ttl, recv_buf_size, max_message_size)",
                            ));
                        }
                    }
                }
                Ok(ProviderUrl::Udpm(cfg))
            }
            other => Err(UrlError::UnsupportedProvider {
                url: url.into(),
                provider: other.into(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_url_resolves_env_then_default() {
        assert_eq!(resolve_url_with("", None), DEFAULT_URL);
        assert_eq!(resolve_url_with(" ", Some("")), DEFAULT_URL);
        assert_eq!(resolve_url_with("", Some("memq://x")), "memq://x");
        assert_eq!(
            resolve_url_with("udpm://239.1.1.1:1", Some("memq://x")),
            "udpm://239.1.1.1:1"
        );
    }

    #[test]
    fn parses_udpm_and_memq() {
        let ProviderUrl::Udpm(c) = ProviderUrl::parse("udpm://239.255.76.67:7667?ttl=0").unwrap()
        else {
            panic!()
        };
        assert_eq!(c, UdpmConfig::default());
        let ProviderUrl::Udpm(c) =
            ProviderUrl::parse("udpm://239.1.2.3:4000?ttl=1&recv_buf_size=2097152").unwrap()
        else {
            panic!()
        };
        assert_eq!(
            (c.group, c.port, c.ttl, c.recv_buf_size),
            (Ipv4Addr::new(239, 1, 2, 3), 4000, 1, Some(2097152))
        );
        assert_eq!(
            ProviderUrl::parse("udpm://").unwrap(),
            ProviderUrl::Udpm(UdpmConfig::default())
        );
        assert_eq!(
            ProviderUrl::parse("memq://").unwrap(),
            ProviderUrl::Memq { name: None }
        );
        assert_eq!(
            ProviderUrl::parse("memq://bus").unwrap(),
            ProviderUrl::Memq {
                name: Some("bus".into())
            }
        );
        for bad in [
            "udpm://10.0.0.1:7667",
            "udpm://239.0.0.1:x",
            "udpm://239.0.0.1:1?ttl=300",
            "udpm://239.0.0.1:1?foo=1",
            "tcpq://localhost",
            "239.0.0.1",
        ] {
            assert!(ProviderUrl::parse(bad).is_err(), "{bad}");
        }
    }
}
