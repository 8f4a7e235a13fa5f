//! Reassembly of `LC03` fragment sets with bounded memory.
//!
//! A set is keyed by (sender address, sequence number). Memory is bounded by
//! [`ReassemblyLimits`]: a message larger than `max_message_size` is refused on
//! its first fragment; at most `max_pending` sets and `max_pending_bytes`
//! bytes are buffered (the oldest set is evicted to make room); a set not
//! completed within `timeout` is discarded. A fragment whose header disagrees
//! with its set (size or count) restarts the set, as the official receiver
//! does when a sender moves on. Duplicated fragments are ignored.

use crate::packet::Fragment;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Bounds on reassembly memory and time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReassemblyLimits {
    /// Largest message accepted (bytes of payload).
    pub max_message_size: usize,
    /// Total payload bytes buffered across incomplete sets.
    pub max_pending_bytes: usize,
    /// Incomplete sets buffered at once.
    pub max_pending: usize,
    /// Age after which an incomplete set is discarded.
    pub timeout: Duration,
}

impl Default for ReassemblyLimits {
    fn default() -> Self {
        ReassemblyLimits {
            max_message_size: 64 << 20,
            max_pending_bytes: 128 << 20,
            max_pending: 16,
            timeout: Duration::from_secs(2),
        }
    }
}

/// What happened to one fragment.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FragmentOutcome {
    /// The fragment completed its message.
    Complete {
        /// Channel (from fragment 0).
        channel: String,
        /// Reassembled payload.
        payload: Vec<u8>,
        /// Sender's sequence number.
        seq: u32,
    },
    /// Stored; the set is still incomplete.
    Pending,
    /// Already had this fragment.
    Duplicate,
    /// Refused: the message is larger than the limits allow.
    Oversized,
    /// All fragments arrived but they did not cover the payload exactly.
    Malformed,
}

#[derive(Debug)]
struct Pending {
    from: SocketAddr,
    seq: u32,
    msg_size: u32,
    count: u16,
    channel: Option<String>,
    data: Vec<u8>,
    have: Vec<u64>,
    received: u16,
    bytes: usize,
    started: Instant,
}

impl Pending {
    fn has(&self, i: u16) -> bool {
        self.have[i as usize / 64] & (1 << (i % 64)) != 0
    }
    fn set(&mut self, i: u16) {
        self.have[i as usize / 64] |= 1 << (i % 64);
    }
}

/// Reassembles fragment sets; see the module docs for its limits.
#[derive(Debug)]
pub struct Reassembler {
    limits: ReassemblyLimits,
    pending: Vec<Pending>,
    buffered: usize,
    discarded: u64,
}

impl Reassembler {
    /// An empty reassembler.
    pub fn new(limits: ReassemblyLimits) -> Self {
        Reassembler {
            limits,
            pending: Vec::new(),
            buffered: 0,
            discarded: 0,
        }
    }

    /// The limits in force.
    pub fn limits(&self) -> ReassemblyLimits {
        self.limits
    }

    /// Incomplete sets discarded so far (evicted, timed out or restarted).
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    /// Incomplete sets held now.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Payload bytes held now.
    pub fn buffered_bytes(&self) -> usize {
        self.buffered
    }

    fn remove(&mut self, i: usize) {
        let p = self.pending.swap_remove(i);
        self.buffered -= p.data.len();
        self.discarded += 1;
    }

    /// Discard sets older than the timeout; returns how many.
    pub fn expire(&mut self, now: Instant) -> usize {
        let before = self.discarded;
        let mut i = 0;
        while i < self.pending.len() {
            if now.saturating_duration_since(self.pending[i].started) > self.limits.timeout {
                self.remove(i);
            } else {
                i += 1;
            }
        }
        (self.discarded - before) as usize
    }

    fn evict_oldest(&mut self) {
        if let Some((i, _)) = self
            .pending
            .iter()
            .enumerate()
            .min_by_key(|(_, p)| p.started)
        {
            self.remove(i);
        }
    }

    /// Add one parsed fragment received from `from` at `now`.
    pub fn push(&mut self, from: SocketAddr, f: &Fragment<'_>, now: Instant) -> FragmentOutcome {
        self.expire(now);
        let size = f.msg_size as usize;
        if size > self.limits.max_message_size || size > self.limits.max_pending_bytes {
            return FragmentOutcome::Oversized;
        }
        let mut idx = self
            .pending
            .iter()
            .position(|p| p.from == from && p.seq == f.seq);
        if let Some(i) = idx
            && (self.pending[i].msg_size != f.msg_size || self.pending[i].count != f.count)
        {
            self.remove(i);
            idx = None;
        }
        let i = match idx {
            Some(i) => i,
            None => {
                if f.count == 1 && f.offset == 0 && f.data.len() == size {
                    // A set of one: no buffering needed.
                    return FragmentOutcome::Complete {
                        channel: f.channel.unwrap_or_default().to_string(),
                        payload: f.data.to_vec(),
                        seq: f.seq,
                    };
                }
                while !self.pending.is_empty()
                    && (self.pending.len() >= self.limits.max_pending
                        || self.buffered + size > self.limits.max_pending_bytes)
                {
                    self.evict_oldest();
                }
                self.pending.push(Pending {
                    from,
                    seq: f.seq,
                    msg_size: f.msg_size,
                    count: f.count,
                    channel: None,
                    data: vec![0u8; size],
                    have: vec![0u64; (f.count as usize).div_ceil(64)],
                    received: 0,
                    bytes: 0,
                    started: now,
                });
                self.buffered += size;
                self.pending.len() - 1
            }
        };
        let p = &mut self.pending[i];
        if p.has(f.index) {
            return FragmentOutcome::Duplicate;
        }
        p.set(f.index);
        p.received += 1;
        p.bytes += f.data.len();
        let off = f.offset as usize;
        // parse_datagram guarantees off + len <= msg_size.
        if let Some(dst) = p.data.get_mut(off..off + f.data.len()) {
            dst.copy_from_slice(f.data);
        }
        if let Some(c) = f.channel {
            p.channel = Some(c.to_string());
        }
        if p.received < p.count {
            return FragmentOutcome::Pending;
        }
        let p = self.pending.swap_remove(i);
        self.buffered -= p.data.len();
        match p.channel {
            Some(channel) if p.bytes == p.data.len() => FragmentOutcome::Complete {
                channel,
                payload: p.data,
                seq: p.seq,
            },
            _ => FragmentOutcome::Malformed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::packet::{Datagram, MAX_DATAGRAM_SIZE, build_datagrams, parse_datagram};

    fn frags(seq: u32, payload: &[u8]) -> Vec<Vec<u8>> {
        build_datagrams("CH", seq, payload, MAX_DATAGRAM_SIZE).unwrap()
    }

    fn push_all(
        r: &mut Reassembler,
        from: SocketAddr,
        dgs: &[Vec<u8>],
        now: Instant,
    ) -> Vec<FragmentOutcome> {
        dgs.iter()
            .map(|d| match parse_datagram(d).unwrap() {
                Datagram::Fragment(f) => r.push(from, &f, now),
                Datagram::Short { .. } => panic!("short"),
            })
            .collect()
    }

    #[test]
    fn reassembles_out_of_order_and_ignores_duplicates() {
        let payload: Vec<u8> = (0..150_000u32).map(|i| i as u8).collect();
        let mut d = frags(3, &payload);
        d.reverse();
        d.insert(1, d[0].clone());
        let from: SocketAddr = "127.0.0.1:5000".parse().unwrap();
        let mut r = Reassembler::new(ReassemblyLimits::default());
        let out = push_all(&mut r, from, &d, Instant::now());
        assert_eq!(out[1], FragmentOutcome::Duplicate);
        let FragmentOutcome::Complete {
            channel,
            payload: got,
            seq,
        } = out.last().unwrap().clone()
        else {
            panic!("{out:?}")
        };
        assert_eq!((channel.as_str(), seq), ("CH", 3));
        assert_eq!(got, payload);
        assert_eq!((r.pending(), r.buffered_bytes()), (0, 0));
    }

    #[test]
    fn bounded_and_expiring() {
        let payload = vec![1u8; 100_000];
        let from: SocketAddr = "127.0.0.1:5000".parse().unwrap();
        let limits = ReassemblyLimits {
            max_message_size: 200_000,
            max_pending_bytes: 250_000,
            max_pending: 4,
            timeout: Duration::from_millis(100),
        };
        let mut r = Reassembler::new(limits);
        let t0 = Instant::now();
        for seq in 0..5 {
            let d = frags(seq, &payload);
            assert_eq!(
                push_all(&mut r, from, &d[..1], t0),
                [FragmentOutcome::Pending]
            );
            assert!(r.buffered_bytes() <= 250_000);
        }
        assert_eq!(r.pending(), 2);
        assert_eq!(r.discarded(), 3);
        assert_eq!(r.expire(t0 + Duration::from_millis(150)), 2);
        assert_eq!(r.pending(), 0);
        let big = frags(9, &vec![0u8; 300_000]);
        assert_eq!(
            push_all(&mut r, from, &big[..1], t0),
            [FragmentOutcome::Oversized]
        );
    }
}
