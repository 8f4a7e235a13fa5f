//! LCM event logs, the format of `lcm-logger` and `lcm.EventLog`.
//!
//! A log is a sequence of events, each:
//!
//! | field        | type     |
//! |--------------|----------|
//! | sync word    | BE u32 `0xEDA1DA01` |
//! | event number | BE u64 (0, 1, 2, ... as written) |
//! | timestamp    | BE i64, microseconds since the Unix epoch |
//! | channel len  | BE u32 |
//! | data len     | BE u32 |
//! | channel      | bytes (no NUL) |
//! | data         | bytes |
//!
//! Reading policy ([`Resync`]):
//! - [`Resync::Strict`] (default): the first bad sync word, implausible
//!   length (channel over [`LogReader::with_limits`]' channel limit, or data
//!   over its event limit) or non-UTF-8 channel is returned as an error naming
//!   the byte offset of the event, and iteration ends there.
//! - [`Resync::Scan`]: such corruption is skipped by scanning forward byte by
//!   byte to the next sync word (as the C reader does); the number of
//!   corrupt regions and bytes skipped are available from
//!   [`LogReader::resyncs`] and [`LogReader::skipped_bytes`].
//!
//! In both modes a file that ends inside an event (a log still being
//! written, or cut short) yields one [`LogError::Truncated`] naming the event
//! offset and the field cut, then ends. Memory use is bounded by the largest
//! event actually present, never by a corrupt length field.

use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::Path;

/// The sync word that starts every event.
pub const SYNC_WORD: u32 = 0xEDA1_DA01;
/// Bytes before the channel name.
pub const EVENT_HEADER_SIZE: usize = 28;
/// Default longest channel name accepted when reading.
pub const DEFAULT_MAX_CHANNEL: usize = 4096;
/// Default largest event data accepted when reading (LCM's own limit, 256 MiB).
pub const DEFAULT_MAX_DATA: usize = 1 << 28;

/// One logged event.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogEvent {
    /// Event number as stored.
    pub event_number: u64,
    /// Timestamp, microseconds since the Unix epoch.
    pub utime: i64,
    /// Channel.
    pub channel: String,
    /// Message bytes.
    pub data: Vec<u8>,
    /// Byte offset of the event's sync word in the file.
    pub offset: u64,
}

/// Errors reading or writing a log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be opened or created.
    #[error("{path}: {source}")]
    Open {
        /// Path.
        path: String,
        /// OS error.
        #[source]
        source: io::Error,
    },
    /// I/O failed at an offset.
    #[error("I/O error at byte offset {offset}: {source}")]
    Io {
        /// Offset in the log.
        offset: u64,
        /// OS error.
        #[source]
        source: io::Error,
    },
    /// No sync word where an event should start.
    #[error("bad sync word {found:#010x} at byte offset {offset} (expected 0xeda1da01)")]
    BadSync {
        /// Offset of the would-be event.
        offset: u64,
        /// What was there.
        found: u32,
    },
    /// The file ends inside an event.
    #[error(
        "log truncated in the event at byte offset {offset}: {field} needs {needed} bytes, {available} left"
    )]
    Truncated {
        /// Offset of the event.
        offset: u64,
        /// Part being read (header, channel, data).
        field: &'static str,
        /// Bytes needed.
        needed: u64,
        /// Bytes present.
        available: u64,
    },
    /// A length field beyond the reader's limits.
    #[error("event at byte offset {offset}: {field} length {len} exceeds the limit {max}")]
    TooLong {
        /// Offset of the event.
        offset: u64,
        /// `channel` or `data`.
        field: &'static str,
        /// Length read.
        len: u64,
        /// Limit in force.
        max: u64,
    },
    /// The channel name is not UTF-8.
    #[error("event at byte offset {offset}: channel name is not valid UTF-8")]
    ChannelNotUtf8 {
        /// Offset of the event.
        offset: u64,
    },
    /// The writer was given a channel longer than a u32 can say.
    #[error("cannot log {what} of {len} bytes")]
    WriteTooLong {
        /// `channel` or `data`.
        what: &'static str,
        /// Length.
        len: usize,
    },
}

/// What the reader does on corruption (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Resync {
    /// Report the first corruption and stop.
    #[default]
    Strict,
    /// Skip forward to the next sync word.
    Scan,
}

/// Iterator over the events of a log.
pub struct LogReader<R: Read> {
    src: R,
    buf: Vec<u8>,
    pos: usize,
    eof: bool,
    /// File offset of `buf[0]`.
    base: u64,
    policy: Resync,
    max_channel: usize,
    max_data: usize,
    done: bool,
    skipped: u64,
    resyncs: u64,
}

impl<R: Read> std::fmt::Debug for LogReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogReader")
            .field("offset", &self.offset())
            .field("policy", &self.policy)
            .finish()
    }
}

impl LogReader<File> {
    /// Open a log file (the reader buffers by itself).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, LogError> {
        let p = path.as_ref();
        let f = File::open(p).map_err(|source| LogError::Open {
            path: p.display().to_string(),
            source,
        })?;
        Ok(LogReader::new(f))
    }
}

enum Step {
    Event(LogEvent),
    Corrupt(LogError),
    Fatal(LogError),
    End,
}

impl<R: Read> LogReader<R> {
    /// A strict reader with default limits.
    pub fn new(src: R) -> Self {
        LogReader {
            src,
            buf: Vec::new(),
            pos: 0,
            eof: false,
            base: 0,
            policy: Resync::Strict,
            max_channel: DEFAULT_MAX_CHANNEL,
            max_data: DEFAULT_MAX_DATA,
            done: false,
            skipped: 0,
            resyncs: 0,
        }
    }

    /// Set the corruption policy.
    pub fn with_resync(mut self, policy: Resync) -> Self {
        self.policy = policy;
        self
    }

    /// Set the longest channel and largest data accepted.
    pub fn with_limits(mut self, max_channel: usize, max_data: usize) -> Self {
        self.max_channel = max_channel;
        self.max_data = max_data;
        self
    }

    /// Byte offset of the next unread byte.
    pub fn offset(&self) -> u64 {
        self.base + self.pos as u64
    }

    /// Bytes skipped by [`Resync::Scan`].
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped
    }

    /// Corrupt regions skipped by [`Resync::Scan`].
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }

    /// Make `n` bytes available from `pos` if the source has them; returns
    /// how many are available (less than `n` only at end of input).
    fn fill(&mut self, n: usize) -> Result<usize, LogError> {
        if self.pos > 1 << 16 && self.pos * 2 > self.buf.len() {
            self.buf.drain(..self.pos);
            self.base += self.pos as u64;
            self.pos = 0;
        }
        while self.buf.len() - self.pos < n && !self.eof {
            let want = (n - (self.buf.len() - self.pos)).clamp(8192, 1 << 20);
            let old = self.buf.len();
            self.buf.resize(old + want, 0);
            match self.src.read(&mut self.buf[old..]) {
                Ok(0) => {
                    self.buf.truncate(old);
                    self.eof = true;
                }
                Ok(k) => self.buf.truncate(old + k),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => self.buf.truncate(old),
                Err(source) => {
                    self.buf.truncate(old);
                    return Err(LogError::Io {
                        offset: self.base + old as u64,
                        source,
                    });
                }
            }
        }
        Ok((self.buf.len() - self.pos).min(n))
    }

    fn be32(&self, at: usize) -> u32 {
        let mut a = [0u8; 4];
        a.copy_from_slice(&self.buf[at..at + 4]);
        u32::from_be_bytes(a)
    }

    fn be64(&self, at: usize) -> u64 {
        let mut a = [0u8; 8];
        a.copy_from_slice(&self.buf[at..at + 8]);
        u64::from_be_bytes(a)
    }

    fn step(&mut self) -> Step {
        let offset = self.offset();
        let have = match self.fill(EVENT_HEADER_SIZE) {
            Ok(h) => h,
            Err(e) => return Step::Fatal(e),
        };
        if have == 0 {
            return Step::End;
        }
        if have >= 4 && self.be32(self.pos) != SYNC_WORD {
            return Step::Corrupt(LogError::BadSync {
                offset,
                found: self.be32(self.pos),
            });
        }
        if have < EVENT_HEADER_SIZE {
            if have < 4 {
                // Fewer than 4 bytes: not even a sync word.
                let mut w = [0u8; 4];
                w[..have].copy_from_slice(&self.buf[self.pos..self.pos + have]);
                if !SYNC_WORD.to_be_bytes().starts_with(&w[..have]) {
                    return Step::Corrupt(LogError::BadSync {
                        offset,
                        found: u32::from_be_bytes(w),
                    });
                }
            }
            return Step::Fatal(LogError::Truncated {
                offset,
                field: "event header",
                needed: EVENT_HEADER_SIZE as u64,
                available: have as u64,
            });
        }
        let p = self.pos;
        let event_number = self.be64(p + 4);
        let utime = self.be64(p + 12) as i64;
        let clen = self.be32(p + 20) as u64;
        let dlen = self.be32(p + 24) as u64;
        if clen > self.max_channel as u64 {
            return Step::Corrupt(LogError::TooLong {
                offset,
                field: "channel",
                len: clen,
                max: self.max_channel as u64,
            });
        }
        if dlen > self.max_data as u64 {
            return Step::Corrupt(LogError::TooLong {
                offset,
                field: "data",
                len: dlen,
                max: self.max_data as u64,
            });
        }
        let total = EVENT_HEADER_SIZE + clen as usize + dlen as usize;
        let have = match self.fill(total) {
            Ok(h) => h,
            Err(e) => return Step::Fatal(e),
        };
        let p = self.pos;
        let cstart = p + EVENT_HEADER_SIZE;
        if have < EVENT_HEADER_SIZE + clen as usize {
            return Step::Fatal(LogError::Truncated {
                offset,
                field: "channel",
                needed: clen,
                available: (have - EVENT_HEADER_SIZE) as u64,
            });
        }
        let channel = match std::str::from_utf8(&self.buf[cstart..cstart + clen as usize]) {
            Ok(c) => c.to_string(),
            Err(_) => return Step::Corrupt(LogError::ChannelNotUtf8 { offset }),
        };
        if have < total {
            return Step::Fatal(LogError::Truncated {
                offset,
                field: "data",
                needed: dlen,
                available: (have - EVENT_HEADER_SIZE - clen as usize) as u64,
            });
        }
        let dstart = cstart + clen as usize;
        let data = self.buf[dstart..dstart + dlen as usize].to_vec();
        self.pos += total;
        Step::Event(LogEvent {
            event_number,
            utime,
            channel,
            data,
            offset,
        })
    }

    /// Skip at least one byte, then to the next sync word (or the end).
    fn scan_forward(&mut self) -> Result<(), LogError> {
        let start = self.offset();
        self.pos += 1;
        let sync = SYNC_WORD.to_be_bytes();
        loop {
            let have = self.fill(1 << 16)?;
            if have < 4 {
                if self.eof {
                    // Keep a possible partial sync word for the truncation report.
                    if have > 0 && sync.starts_with(&self.buf[self.pos..self.pos + have]) {
                        break;
                    }
                    self.pos += have;
                    break;
                }
                continue;
            }
            let window = &self.buf[self.pos..self.pos + have];
            if let Some(i) = window.windows(4).position(|w| w == sync) {
                self.pos += i;
                break;
            }
            self.pos += have - 3;
        }
        self.skipped += self.offset() - start;
        self.resyncs += 1;
        Ok(())
    }

    /// The next event, `Ok(None)` at the end of the log.
    pub fn next_event(&mut self) -> Result<Option<LogEvent>, LogError> {
        loop {
            if self.done {
                return Ok(None);
            }
            match self.step() {
                Step::Event(e) => return Ok(Some(e)),
                Step::End => {
                    self.done = true;
                    return Ok(None);
                }
                Step::Fatal(e) => {
                    self.done = true;
                    return Err(e);
                }
                Step::Corrupt(e) => match self.policy {
                    Resync::Strict => {
                        self.done = true;
                        return Err(e);
                    }
                    Resync::Scan => {
                        if let Err(e) = self.scan_forward() {
                            self.done = true;
                            return Err(e);
                        }
                    }
                },
            }
        }
    }
}

impl<R: Read> Iterator for LogReader<R> {
    type Item = Result<LogEvent, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_event().transpose()
    }
}

impl<R: Read> std::iter::FusedIterator for LogReader<R> {}

/// Writes events in lcm-logger's format, numbering them from 0.
pub struct LogWriter<W: Write> {
    out: W,
    next_event: u64,
    offset: u64,
}

impl<W: Write> std::fmt::Debug for LogWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogWriter")
            .field("next_event", &self.next_event)
            .field("offset", &self.offset)
            .finish()
    }
}

impl LogWriter<BufWriter<File>> {
    /// Create (truncate) a log file.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, LogError> {
        let p = path.as_ref();
        let f = File::create(p).map_err(|source| LogError::Open {
            path: p.display().to_string(),
            source,
        })?;
        Ok(LogWriter::new(BufWriter::new(f)))
    }
}

impl<W: Write> LogWriter<W> {
    /// A writer over `out`.
    pub fn new(out: W) -> Self {
        LogWriter {
            out,
            next_event: 0,
            offset: 0,
        }
    }

    /// Bytes written so far.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// Append one event; returns its event number.
    pub fn write_event(&mut self, utime: i64, channel: &str, data: &[u8]) -> Result<u64, LogError> {
        let clen = u32::try_from(channel.len()).map_err(|_| LogError::WriteTooLong {
            what: "channel",
            len: channel.len(),
        })?;
        let dlen = u32::try_from(data.len()).map_err(|_| LogError::WriteTooLong {
            what: "data",
            len: data.len(),
        })?;
        let n = self.next_event;
        let mut head = [0u8; EVENT_HEADER_SIZE];
        head[0..4].copy_from_slice(&SYNC_WORD.to_be_bytes());
        head[4..12].copy_from_slice(&n.to_be_bytes());
        head[12..20].copy_from_slice(&utime.to_be_bytes());
        head[20..24].copy_from_slice(&clen.to_be_bytes());
        head[24..28].copy_from_slice(&dlen.to_be_bytes());
        let offset = self.offset;
        let io = |source| LogError::Io { offset, source };
        self.out.write_all(&head).map_err(io)?;
        self.out.write_all(channel.as_bytes()).map_err(io)?;
        self.out.write_all(data).map_err(io)?;
        self.offset += (EVENT_HEADER_SIZE + channel.len() + data.len()) as u64;
        self.next_event += 1;
        Ok(n)
    }

    /// Append a received message with its receive time.
    pub fn write_message(&mut self, msg: &crate::Message) -> Result<u64, LogError> {
        self.write_event(msg.recv_utime, &msg.channel, &msg.data)
    }

    /// Flush buffered bytes.
    pub fn flush(&mut self) -> Result<(), LogError> {
        let offset = self.offset;
        self.out
            .flush()
            .map_err(|source| LogError::Io { offset, source })
    }

    /// Flush and return the inner writer.
    pub fn into_inner(mut self) -> Result<W, LogError> {
        self.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_log() -> Vec<u8> {
        let mut w = LogWriter::new(Vec::new());
        w.write_event(10, "A", b"one").unwrap();
        w.write_event(20, "BB", b"").unwrap();
        w.write_event(30, "C", &[9u8; 100_000]).unwrap();
        w.into_inner().unwrap()
    }

    #[test]
    fn roundtrip() {
        let bytes = sample_log();
        let ev: Vec<LogEvent> = LogReader::new(&bytes[..]).map(Result::unwrap).collect();
        assert_eq!(ev.len(), 3);
        assert_eq!(
            (
                ev[0].event_number,
                ev[0].utime,
                ev[0].channel.as_str(),
                ev[0].offset
            ),
            (0, 10, "A", 0)
        );
        assert_eq!(
            (ev[1].event_number, ev[1].data.len(), ev[1].offset),
            (1, 0, 32)
        );
        assert_eq!(ev[2].data.len(), 100_000);
    }

    #[test]
    fn truncation_names_offset() {
        let bytes = sample_log();
        for cut in [1, 5, 27, 29, 31, 32 + 28 + 1, bytes.len() - 1] {
            let mut r = LogReader::new(&bytes[..cut]);
            let items: Vec<_> = r.by_ref().collect();
            let last = items.last().unwrap();
            let e = last.as_ref().unwrap_err();
            assert!(matches!(e, LogError::Truncated { .. }), "cut {cut}: {e}");
            assert!(e.to_string().contains("byte offset"), "{e}");
            assert!(r.next().is_none());
        }
    }

    #[test]
    fn strict_stops_scan_resyncs() {
        let mut bytes = sample_log();
        bytes[32] ^= 0xff; // break the second event's sync word
        let strict: Vec<_> = LogReader::new(&bytes[..]).collect();
        assert_eq!(strict.len(), 2);
        let e = strict[1].as_ref().unwrap_err();
        assert!(matches!(e, LogError::BadSync { offset: 32, .. }), "{e}");
        let mut scan = LogReader::new(&bytes[..]).with_resync(Resync::Scan);
        let ev: Vec<LogEvent> = scan.by_ref().map(Result::unwrap).collect();
        assert_eq!(
            ev.iter().map(|e| e.event_number).collect::<Vec<_>>(),
            [0, 2]
        );
        assert_eq!((scan.resyncs(), scan.skipped_bytes()), (1, 30));
        // A corrupt length is skipped too, without allocating it.
        let mut bytes = sample_log();
        bytes[32 + 24..32 + 28].copy_from_slice(&u32::MAX.to_be_bytes());
        let ev: Vec<_> = LogReader::new(&bytes[..])
            .with_resync(Resync::Scan)
            .map(Result::unwrap)
            .collect();
        assert_eq!(ev.len(), 2);
    }
}
