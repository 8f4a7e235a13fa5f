//! Publish/subscribe over an LCM provider, driven from the caller's loop.
//!
//! ```no_run
//! use lcm_bridge::{Lcm, types::umbrella::Dispatch};
//! use std::time::Duration;
//!
//! let mut lcm = Lcm::new("udpm://239.255.76.67:7667?ttl=0")?;
//! let sub = lcm.subscribe_msg::<Dispatch>("UMBRELLA_DISPATCH_.*")?;
//! lcm.publish_msg("UMBRELLA_DISPATCH_uav1", &Dispatch::default())?;
//! while let Some(msg) = lcm.recv_timeout(Duration::from_millis(10))? {
//!     if msg.matches(sub) {
//!         let d: Dispatch = msg.decode()?;
//!         println!("{} -> {:?}", msg.channel, d.kind);
//!     }
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Nothing runs in the background: datagrams are read, reassembled and
//! matched against the subscriptions inside [`Lcm::poll`] and
//! [`Lcm::recv_timeout`], so between calls they wait in the kernel's socket
//! buffer (size it with `recv_buf_size` for bursts of large messages).
//!
//! Sequence numbers are kept per channel (the official library keeps one
//! counter per instance; receivers use the number only to group fragments,
//! which they also key by sender, so both interoperate), so a subscriber can
//! spot gaps in one channel through [`Message::seq`].
//!
//! Bad input never panics: every datagram or message that is rejected is
//! counted in [`Stats`] and dropped.

mod memq;
mod udpm;

use crate::codec::{DecodeError, EncodeError, LcmMessage, fingerprint_of};
use crate::fragments::{FragmentOutcome, Reassembler};
use crate::packet::{self, Datagram, MAX_DATAGRAM_SIZE, PacketError};
use crate::url::{ProviderUrl, UdpmConfig, UrlError};
use regex::Regex;
use std::collections::HashMap;
use std::io;
use std::net::SocketAddr;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// errno of "no such device" on Linux and the BSDs.
const ENODEV: i32 = 19;

/// Datagrams one [`Lcm::poll`] call processes at most before returning.
pub const MAX_POLL_BATCH: usize = 4096;

/// Counters of what the transport saw; all monotonic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stats {
    /// Datagrams read from the network (or events from memq).
    pub datagrams: u64,
    /// Fragments among them.
    pub fragments: u64,
    /// Complete messages (short or reassembled).
    pub received: u64,
    /// Messages handed to the caller.
    pub delivered: u64,
    /// Complete messages on channels no subscription matched.
    pub unsubscribed: u64,
    /// Datagrams or reassembled messages that did not parse (bad magic,
    /// truncated header, unterminated or non-UTF-8 channel, bad fragment
    /// header, fragments not covering the payload).
    pub dropped_malformed: u64,
    /// Messages whose fingerprint matched none of the typed subscriptions
    /// their channel matched.
    pub dropped_fingerprint: u64,
    /// Datagrams refused for size: channel over 63 bytes, datagram larger
    /// than the receive buffer, fragmented message over the reassembly limit.
    pub dropped_oversized: u64,
    /// Fragment sets discarded before completion (timeout, eviction, restart).
    pub fragments_incomplete: u64,
    /// Duplicate fragments ignored.
    pub fragments_duplicate: u64,
    /// Messages dropped because an in-process queue was full.
    pub dropped_queue_full: u64,
    /// [`Lcm::decode`] calls that failed.
    pub decode_errors: u64,
    /// Messages published.
    pub published: u64,
    /// Datagrams sent.
    pub datagrams_sent: u64,
}

/// Errors of the transport.
#[derive(Debug, thiserror::Error)]
pub enum LcmError {
    /// The URL is unusable.
    #[error(transparent)]
    Url(#[from] UrlError),
    /// A socket operation failed.
    #[error("LCM {url}: {op} failed: {source}")]
    Io {
        /// Provider URL.
        url: String,
        /// Operation (bind, IP_ADD_MEMBERSHIP, sendto, recvfrom, ...).
        op: &'static str,
        /// OS error.
        #[source]
        source: io::Error,
    },
    /// Joining or sending to the multicast group failed because no route or
    /// interface leads there.
    #[error(
        "LCM {url}: no route to multicast group {group} ({source}); on a host without a default route add one, \
         e.g. `ip route add 224.0.0.0/4 dev lo`"
    )]
    NoMulticastRoute {
        /// Provider URL.
        url: String,
        /// The group.
        group: String,
        /// OS error.
        #[source]
        source: io::Error,
    },
    /// Channel name or message size not allowed on the wire.
    #[error("cannot publish on {channel:?}: {source}")]
    Publish {
        /// Channel.
        channel: String,
        /// Why.
        #[source]
        source: PacketError,
    },
    /// A message could not be encoded (inconsistent array sizes).
    #[error("cannot publish on {channel:?}: {source}")]
    Encode {
        /// Channel.
        channel: String,
        /// Why.
        #[source]
        source: EncodeError,
    },
    /// A subscription pattern is not a valid regular expression.
    #[error("bad channel pattern {pattern:?}: {source}")]
    Pattern {
        /// The pattern.
        pattern: String,
        /// Regex error.
        #[source]
        source: Box<regex::Error>,
    },
}

/// Handle of one subscription; compare with [`Message::matches`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Subscription(u64);

impl Subscription {
    /// Numeric id (unique within one [`Lcm`]).
    pub fn id(self) -> u64 {
        self.0
    }
}

/// Which channels a subscription takes.
#[derive(Debug, Clone)]
pub enum ChannelFilter {
    /// Exactly this channel.
    Exact(String),
    /// Channels matching this regex over the whole name (LCM anchors
    /// patterns: `ROBOT_.*` matches `ROBOT_1`, not `X_ROBOT_1`).
    Regex(Regex),
}

impl ChannelFilter {
    /// An anchored regex filter, as LCM's `subscribe`.
    pub fn regex(pattern: &str) -> Result<ChannelFilter, LcmError> {
        Regex::new(&format!("^(?:{pattern})$"))
            .map(ChannelFilter::Regex)
            .map_err(|e| LcmError::Pattern {
                pattern: pattern.to_string(),
                source: Box::new(e),
            })
    }

    /// True when `channel` passes.
    pub fn matches(&self, channel: &str) -> bool {
        match self {
            ChannelFilter::Exact(c) => c == channel,
            ChannelFilter::Regex(r) => r.is_match(channel),
        }
    }
}

#[derive(Debug)]
struct SubEntry {
    id: Subscription,
    filter: ChannelFilter,
    fingerprint: Option<u64>,
}

/// One received message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    /// Channel it arrived on.
    pub channel: String,
    /// Encoded message (fingerprint + body for LCM types).
    pub data: Vec<u8>,
    /// Sender's sequence number.
    pub seq: u32,
    /// Sender's address (`None` for memq).
    pub source: Option<SocketAddr>,
    /// Receive time, microseconds since the Unix epoch (what logs record).
    pub recv_utime: i64,
    /// Subscriptions it matched (at least one).
    pub subscriptions: Vec<Subscription>,
}

impl Message {
    /// True when `sub` matched this message.
    pub fn matches(&self, sub: Subscription) -> bool {
        self.subscriptions.contains(&sub)
    }

    /// The leading fingerprint, if the payload has 8 bytes.
    pub fn fingerprint(&self) -> Option<u64> {
        fingerprint_of(&self.data)
    }

    /// Decode the payload as `T`.
    pub fn decode<T: LcmMessage>(&self) -> Result<T, DecodeError> {
        T::decode(&self.data)
    }
}

enum Provider {
    Udpm(Box<udpm::Udpm>),
    Memq(memq::Memq),
}

/// An LCM instance: one provider, its subscriptions and counters.
pub struct Lcm {
    url: String,
    provider: Provider,
    reassembler: Reassembler,
    subs: Vec<SubEntry>,
    next_sub: u64,
    seqs: HashMap<String, u32>,
    stats: Stats,
    max_datagram: usize,
    group: String,
}

impl std::fmt::Debug for Lcm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Lcm")
            .field("url", &self.url)
            .field("subscriptions", &self.subs.len())
            .field("stats", &self.stats)
            .finish()
    }
}

fn now_utime() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as i64)
        .unwrap_or(0)
}

impl Lcm {
    /// Open the provider named by `url` (empty: `$LCM_DEFAULT_URL`, else the
    /// default `udpm://239.255.76.67:7667?ttl=0`).
    pub fn new(url: &str) -> Result<Lcm, LcmError> {
        let shown = crate::url::resolve_url(url);
        let parsed = ProviderUrl::parse(&shown)?;
        let (provider, reassembler, group) = match &parsed {
            ProviderUrl::Udpm(cfg) => (
                Provider::Udpm(Box::new(Self::open_udpm(&shown, cfg)?)),
                Reassembler::new(cfg.limits),
                cfg.group.to_string(),
            ),
            ProviderUrl::Memq { name } => (
                Provider::Memq(memq::Memq::open(name.as_deref())),
                Reassembler::new(Default::default()),
                String::new(),
            ),
        };
        Ok(Lcm {
            url: shown,
            provider,
            reassembler,
            subs: Vec::new(),
            next_sub: 1,
            seqs: HashMap::new(),
            stats: Stats::default(),
            max_datagram: MAX_DATAGRAM_SIZE,
            group,
        })
    }

    /// Open with `$LCM_DEFAULT_URL`, else the default URL.
    pub fn from_env() -> Result<Lcm, LcmError> {
        Lcm::new("")
    }

    fn open_udpm(url: &str, cfg: &UdpmConfig) -> Result<udpm::Udpm, LcmError> {
        udpm::Udpm::open(cfg).map_err(|e| {
            // ENODEV from IP_ADD_MEMBERSHIP: no interface routes the group.
            if e.op == "IP_ADD_MEMBERSHIP" && e.source.raw_os_error() == Some(ENODEV) {
                LcmError::NoMulticastRoute {
                    url: url.to_string(),
                    group: cfg.group.to_string(),
                    source: e.source,
                }
            } else {
                LcmError::Io {
                    url: url.to_string(),
                    op: e.op,
                    source: e.source,
                }
            }
        })
    }

    /// The URL this instance was opened with (after resolving an empty one).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Counters so far.
    pub fn stats(&self) -> Stats {
        let mut s = self.stats;
        s.fragments_incomplete = self.reassembler.discarded();
        s
    }

    /// Publish raw bytes on `channel` (≤ 63 bytes, no NUL).
    pub fn publish(&mut self, channel: &str, data: &[u8]) -> Result<(), LcmError> {
        packet::check_channel(channel).map_err(|source| LcmError::Publish {
            channel: channel.to_string(),
            source,
        })?;
        let seq = {
            let s = self.seqs.entry(channel.to_string()).or_insert(0);
            let v = *s;
            *s = s.wrapping_add(1);
            v
        };
        match &self.provider {
            Provider::Memq(m) => {
                m.send(channel, data, seq);
                self.stats.datagrams_sent += 1;
            }
            Provider::Udpm(u) => {
                let dgs = packet::build_datagrams(channel, seq, data, self.max_datagram).map_err(
                    |source| LcmError::Publish {
                        channel: channel.to_string(),
                        source,
                    },
                )?;
                for d in &dgs {
                    if let Err(source) = u.send(d) {
                        return Err(
                            if source.kind() == io::ErrorKind::NetworkUnreachable
                                || source.kind() == io::ErrorKind::HostUnreachable
                            {
                                LcmError::NoMulticastRoute {
                                    url: self.url.clone(),
                                    group: self.group.clone(),
                                    source,
                                }
                            } else {
                                LcmError::Io {
                                    url: self.url.clone(),
                                    op: "sendto",
                                    source,
                                }
                            },
                        );
                    }
                    self.stats.datagrams_sent += 1;
                }
            }
        }
        self.stats.published += 1;
        Ok(())
    }

    /// Encode `msg` and publish it.
    pub fn publish_msg<T: LcmMessage>(&mut self, channel: &str, msg: &T) -> Result<(), LcmError> {
        let bytes = msg.try_encode().map_err(|source| LcmError::Encode {
            channel: channel.to_string(),
            source,
        })?;
        self.publish(channel, &bytes)
    }

    /// Subscribe with a custom filter; `fingerprint` restricts delivery to
    /// payloads starting with it (others are counted as
    /// [`Stats::dropped_fingerprint`]).
    pub fn subscribe_with(
        &mut self,
        filter: ChannelFilter,
        fingerprint: Option<u64>,
    ) -> Subscription {
        let id = Subscription(self.next_sub);
        self.next_sub += 1;
        self.subs.push(SubEntry {
            id,
            filter,
            fingerprint,
        });
        id
    }

    /// Subscribe to channels matching `pattern`, a regex anchored at both
    /// ends as in LCM.
    pub fn subscribe(&mut self, pattern: &str) -> Result<Subscription, LcmError> {
        Ok(self.subscribe_with(ChannelFilter::regex(pattern)?, None))
    }

    /// Subscribe to exactly `channel`.
    pub fn subscribe_exact(&mut self, channel: &str) -> Subscription {
        self.subscribe_with(ChannelFilter::Exact(channel.to_string()), None)
    }

    /// Subscribe to `pattern` (anchored regex) for messages of type `T`;
    /// messages with another fingerprint are dropped and counted.
    pub fn subscribe_msg<T: LcmMessage>(
        &mut self,
        pattern: &str,
    ) -> Result<Subscription, LcmError> {
        Ok(self.subscribe_with(ChannelFilter::regex(pattern)?, Some(T::FINGERPRINT)))
    }

    /// Remove a subscription; returns false if it was not active.
    pub fn unsubscribe(&mut self, sub: Subscription) -> bool {
        let before = self.subs.len();
        self.subs.retain(|s| s.id != sub);
        self.subs.len() != before
    }

    /// Decode `msg` as `T`, counting failures in [`Stats::decode_errors`].
    pub fn decode<T: LcmMessage>(&mut self, msg: &Message) -> Result<T, DecodeError> {
        let r = T::decode(&msg.data);
        if r.is_err() {
            self.stats.decode_errors += 1;
        }
        r
    }

    /// The next message for a subscription if one is already available;
    /// never blocks.
    pub fn poll(&mut self) -> Result<Option<Message>, LcmError> {
        self.recv_timeout(Duration::ZERO)
    }

    /// The next message for a subscription, waiting at most `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Message>, LcmError> {
        let deadline = Instant::now() + timeout;
        let is_poll = timeout.is_zero();
        let mut processed = 0usize;
        loop {
            // Under a flood of traffic no subscription wants, give the
            // caller its loop back: at the deadline for recv_timeout, after
            // a bounded batch for poll.
            if processed > 0
                && Instant::now() >= deadline
                && (!is_poll || processed >= MAX_POLL_BATCH)
            {
                return Ok(None);
            }
            processed += 1;
            let now = Instant::now();
            let wait = deadline.saturating_duration_since(now);
            self.reassembler.expire(now);
            let got = match &mut self.provider {
                Provider::Memq(m) => {
                    let (ev, overflow) = m.recv(wait);
                    self.stats.dropped_queue_full += overflow;
                    match ev {
                        None => None,
                        Some(ev) => {
                            self.stats.datagrams += 1;
                            self.stats.received += 1;
                            Some((ev.channel, ev.data, ev.seq, None))
                        }
                    }
                }
                Provider::Udpm(u) => {
                    let r = u.recv(wait).map_err(|source| LcmError::Io {
                        url: self.url.clone(),
                        op: "recvfrom",
                        source,
                    })?;
                    match r {
                        None => None,
                        Some((dg, from, truncated)) => {
                            self.stats.datagrams += 1;
                            if truncated {
                                self.stats.dropped_oversized += 1;
                                continue;
                            }
                            Self::handle_datagram(&mut self.stats, &mut self.reassembler, dg, from)
                        }
                    }
                }
            };
            match got {
                Some((channel, data, seq, source)) => {
                    if let Some(m) = self.route(channel, data, seq, source) {
                        return Ok(Some(m));
                    }
                }
                None => {
                    if Instant::now() >= deadline {
                        return Ok(None);
                    }
                    // A timeout shorter than a datagram's wait, or a spurious
                    // wake-up: go round again until the deadline.
                    if wait.is_zero() {
                        return Ok(None);
                    }
                }
            }
        }
    }

    /// Parse one datagram; returns a complete message, if any.
    #[allow(clippy::type_complexity)]
    fn handle_datagram(
        stats: &mut Stats,
        reasm: &mut Reassembler,
        dg: &[u8],
        from: SocketAddr,
    ) -> Option<(String, Vec<u8>, u32, Option<SocketAddr>)> {
        match packet::parse_datagram(dg) {
            Err(e) => {
                if e.is_oversized() {
                    stats.dropped_oversized += 1;
                } else {
                    stats.dropped_malformed += 1;
                }
                None
            }
            Ok(Datagram::Short {
                seq,
                channel,
                payload,
            }) => {
                stats.received += 1;
                Some((channel.to_string(), payload.to_vec(), seq, Some(from)))
            }
            Ok(Datagram::Fragment(f)) => {
                stats.fragments += 1;
                match reasm.push(from, &f, Instant::now()) {
                    FragmentOutcome::Complete {
                        channel,
                        payload,
                        seq,
                    } => {
                        stats.received += 1;
                        Some((channel, payload, seq, Some(from)))
                    }
                    FragmentOutcome::Pending => None,
                    FragmentOutcome::Duplicate => {
                        stats.fragments_duplicate += 1;
                        None
                    }
                    FragmentOutcome::Oversized => {
                        stats.dropped_oversized += 1;
                        None
                    }
                    FragmentOutcome::Malformed => {
                        stats.dropped_malformed += 1;
                        None
                    }
                }
            }
        }
    }

    fn route(
        &mut self,
        channel: String,
        data: Vec<u8>,
        seq: u32,
        source: Option<SocketAddr>,
    ) -> Option<Message> {
        let mut matched_channel = false;
        let fp = fingerprint_of(&data);
        let mut subscriptions = Vec::new();
        for s in &self.subs {
            if s.filter.matches(&channel) {
                matched_channel = true;
                if s.fingerprint.is_none() || s.fingerprint == fp {
                    subscriptions.push(s.id);
                }
            }
        }
        if subscriptions.is_empty() {
            if matched_channel {
                self.stats.dropped_fingerprint += 1;
            } else {
                self.stats.unsubscribed += 1;
            }
            return None;
        }
        self.stats.delivered += 1;
        Some(Message {
            channel,
            data,
            seq,
            source,
            recv_utime: now_utime(),
            subscriptions,
        })
    }

    /// Feed one raw datagram as if it had arrived from `from` (for tests and
    /// fuzzing of the receive path without a network); returns the message
    /// it completes for a subscription, if any.
    pub fn inject_datagram(&mut self, datagram: &[u8], from: SocketAddr) -> Option<Message> {
        self.stats.datagrams += 1;
        if datagram.len() > 65_535 {
            self.stats.dropped_oversized += 1;
            return None;
        }
        let got = Self::handle_datagram(&mut self.stats, &mut self.reassembler, datagram, from)?;
        self.route(got.0, got.1, got.2, got.3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::umbrella::{Dispatch, RobotStatus};

    #[test]
    fn lcm_is_send() {
        fn assert_send<T: Send>() {}
        assert_send::<Lcm>();
        assert_send::<Message>();
    }

    #[test]
    fn memq_private_roundtrip_and_filters() {
        let mut lcm = Lcm::new("memq://").unwrap();
        let all = lcm.subscribe("ROBOT_.*").unwrap();
        let exact = lcm.subscribe_exact("ROBOT_1");
        let typed = lcm.subscribe_msg::<Dispatch>("DISPATCH").unwrap();
        lcm.publish("ROBOT_1", b"a").unwrap();
        lcm.publish("X_ROBOT_1", b"b").unwrap();
        lcm.publish("ROBOT_2", b"c").unwrap();
        let d = Dispatch {
            robot: "uav1".into(),
            ..Default::default()
        };
        lcm.publish_msg("DISPATCH", &d).unwrap();
        lcm.publish_msg("DISPATCH", &RobotStatus::default())
            .unwrap();
        let m1 = lcm.poll().unwrap().unwrap();
        assert_eq!((m1.channel.as_str(), m1.seq), ("ROBOT_1", 0));
        assert!(m1.matches(all) && m1.matches(exact) && !m1.matches(typed));
        let m2 = lcm.poll().unwrap().unwrap();
        assert_eq!(m2.channel, "ROBOT_2");
        assert!(m2.matches(all) && !m2.matches(exact));
        let m3 = lcm.poll().unwrap().unwrap();
        assert_eq!(lcm.decode::<Dispatch>(&m3).unwrap(), d);
        assert_eq!(m3.seq, 0);
        assert!(lcm.poll().unwrap().is_none());
        let s = lcm.stats();
        assert_eq!(
            (s.unsubscribed, s.dropped_fingerprint, s.delivered),
            (1, 1, 3)
        );
        assert!(lcm.unsubscribe(all));
        assert!(!lcm.unsubscribe(all));
    }

    #[test]
    fn memq_named_bus_is_shared() {
        let mut a = Lcm::new("memq://unit_shared_bus").unwrap();
        let mut b = Lcm::new("memq://unit_shared_bus").unwrap();
        let mut c = Lcm::new("memq://unit_other_bus").unwrap();
        b.subscribe(".*").unwrap();
        c.subscribe(".*").unwrap();
        a.publish("HELLO", b"x").unwrap();
        let m = b.recv_timeout(Duration::from_millis(100)).unwrap().unwrap();
        assert_eq!((m.channel.as_str(), &m.data[..]), ("HELLO", &b"x"[..]));
        assert!(c.poll().unwrap().is_none());
    }

    #[test]
    fn memq_recv_timeout_waits_for_other_thread() {
        let mut rx = Lcm::new("memq://unit_thread_bus").unwrap();
        rx.subscribe("T").unwrap();
        let h = std::thread::spawn(|| {
            let mut tx = Lcm::new("memq://unit_thread_bus").unwrap();
            std::thread::sleep(Duration::from_millis(20));
            tx.publish("T", b"late").unwrap();
        });
        let t0 = Instant::now();
        let m = rx.recv_timeout(Duration::from_secs(5)).unwrap();
        assert_eq!(m.unwrap().data, b"late");
        assert!(t0.elapsed() < Duration::from_secs(4));
        h.join().unwrap();
        let t1 = Instant::now();
        assert!(
            rx.recv_timeout(Duration::from_millis(30))
                .unwrap()
                .is_none()
        );
        assert!(t1.elapsed() >= Duration::from_millis(30));
    }

    #[test]
    fn injected_datagrams_are_counted() {
        let mut lcm = Lcm::new("memq://").unwrap();
        lcm.subscribe_msg::<Dispatch>("D").unwrap();
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        let good = Dispatch::default().encode();
        let dg = packet::build_datagrams("D", 1, &good, MAX_DATAGRAM_SIZE).unwrap();
        assert!(lcm.inject_datagram(&dg[0], from).is_some());
        assert!(lcm.inject_datagram(b"junk", from).is_none());
        let wrong =
            packet::build_datagrams("D", 2, &RobotStatus::default().encode(), MAX_DATAGRAM_SIZE)
                .unwrap();
        assert!(lcm.inject_datagram(&wrong[0], from).is_none());
        let mut long = b"LC02\0\0\0\0".to_vec();
        long.extend_from_slice(&[b'x'; 80]);
        assert!(lcm.inject_datagram(&long, from).is_none());
        let big = vec![7u8; 150_000];
        let frags = packet::build_datagrams("D", 3, &big, MAX_DATAGRAM_SIZE).unwrap();
        assert!(lcm.inject_datagram(&frags[0], from).is_none());
        let s = lcm.stats();
        assert_eq!(
            (
                s.delivered,
                s.dropped_malformed,
                s.dropped_fingerprint,
                s.dropped_oversized,
                s.fragments
            ),
            (1, 1, 1, 1, 1)
        );
    }

    #[test]
    fn publish_rejects_bad_channels() {
        let mut lcm = Lcm::new("memq://").unwrap();
        assert!(matches!(
            lcm.publish(&"c".repeat(64), b""),
            Err(LcmError::Publish { .. })
        ));
        assert!(matches!(lcm.subscribe("("), Err(LcmError::Pattern { .. })));
        // A size field that disagrees with its array cannot make a bad packet: the encoder
        // writes the array's length.
        let mismatched = Dispatch {
            num_group: 2,
            ..Default::default()
        };
        lcm.subscribe_exact("D");
        lcm.publish_msg("D", &mismatched).unwrap();
        let m = lcm
            .recv_timeout(std::time::Duration::from_secs(1))
            .unwrap()
            .unwrap();
        let back = Dispatch::decode(&m.data).unwrap();
        assert_eq!((back.num_group, back.group.len()), (0, 0));
    }
}
