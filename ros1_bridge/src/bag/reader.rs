//! Reading ROS bag v2.0 files with the `rosbag` crate, hardened: the bag header and every
//! top-level record's extent are checked against the file before the crate parses them, so
//! truncated or corrupted bags give an error naming the file and the record offset, never a panic.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};

use super::{BAG_MAGIC, BagError, Connection, OP_BAG_HEADER, OP_CHUNK, parse_fields};
use crate::wire::{RosMessage, RosTime};

/// Largest record header accepted (real headers are tens of bytes; connection topics included).
const MAX_RECORD_HEADER: u64 = 1 << 20;
/// Largest uncompressed chunk accepted (rosbag's default chunk is 768 KiB; a chunk holding one
/// huge message can be larger).
const MAX_CHUNK_SIZE: u64 = 1 << 30;

/// One chunk, as described by its chunk info record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChunkSummary {
    /// Offset of the chunk record in the file.
    pub pos: u64,
    /// Earliest message time in the chunk.
    pub start_time: RosTime,
    /// Latest message time in the chunk.
    pub end_time: RosTime,
    /// `(connection id, message count)` for each connection in the chunk.
    pub counts: Vec<(u32, u32)>,
}

/// One message read from a bag.
#[derive(Debug, Clone)]
pub struct BagMessage {
    /// Its connection (topic, type, definition).
    pub connection: Arc<Connection>,
    /// Record time (when the recorder received it; the `rosbag` crate hands it over as
    /// nanoseconds, so a non-normalized `nsec >= 1e9` comes back normalized).
    pub time: RosTime,
    /// The serialized message.
    pub data: Vec<u8>,
    path: Arc<Path>,
}

impl BagMessage {
    /// Topic of the message.
    pub fn topic(&self) -> &str {
        &self.connection.topic
    }

    /// Type of the message, `pkg/Type`.
    pub fn msg_type(&self) -> &str {
        &self.connection.msg_type
    }

    /// Whether the message's connection carries `T` (same type name and md5sum).
    pub fn is<T: RosMessage>(&self) -> bool {
        self.connection.msg_type == T::TYPE && self.connection.md5sum == T::MD5
    }

    /// Decode the message as `T`, checking the connection's type and md5sum first.
    pub fn decode<T: RosMessage>(&self) -> Result<T, BagError> {
        if !self.is::<T>() {
            return Err(BagError::TypeMismatch {
                path: self.path.to_path_buf(),
                topic: self.connection.topic.clone(),
                expected: format!("{} (md5 {})", T::TYPE, T::MD5),
                found: format!(
                    "{} (md5 {})",
                    self.connection.msg_type, self.connection.md5sum
                ),
            });
        }
        T::deserialize(&self.data).map_err(|source| BagError::Decode {
            path: self.path.to_path_buf(),
            topic: self.connection.topic.clone(),
            time: self.time,
            source: Box::new(source),
        })
    }
}

/// An open, indexed ROS bag v2.0 file.
pub struct BagReader {
    path: Arc<Path>,
    bag: RosBag,
    file_len: u64,
    data_start: u64,
    index_pos: u64,
    header_conn_count: u32,
    header_chunk_count: u32,
    connections: BTreeMap<u32, Arc<Connection>>,
    chunks: Vec<ChunkSummary>,
}

impl std::fmt::Debug for BagReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagReader")
            .field("path", &self.path)
            .field("file_len", &self.file_len)
            .field("index_pos", &self.index_pos)
            .field("connections", &self.connections.len())
            .field("chunks", &self.chunks.len())
            .finish()
    }
}

/// Reads exact byte ranges of the bag for the structural checks.
struct Probe {
    file: File,
    path: Arc<Path>,
    len: u64,
}

impl Probe {
    fn read(&mut self, what: &str, offset: u64, n: u64) -> Result<Vec<u8>, BagError> {
        if offset.saturating_add(n) > self.len {
            return Err(BagError::Truncated {
                path: self.path.to_path_buf(),
                what: what.to_string(),
                offset,
                needed: n,
                file_len: self.len,
            });
        }
        let io = |source| BagError::Io {
            path: self.path.to_path_buf(),
            action: "reading the bag",
            source,
        };
        let mut buf = vec![0u8; n as usize];
        self.file.seek(SeekFrom::Start(offset)).map_err(io)?;
        self.file.read_exact(&mut buf).map_err(io)?;
        Ok(buf)
    }

    fn read_u32(&mut self, what: &str, offset: u64) -> Result<u64, BagError> {
        let b = self.read(what, offset, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64)
    }

    /// Check the record at `offset` lies inside `[offset, limit)`; return its header and the
    /// offset just past it.
    fn record(&mut self, what: &str, offset: u64, limit: u64) -> Result<(Vec<u8>, u64), BagError> {
        let header_len = self.read_u32(what, offset)?;
        if header_len > MAX_RECORD_HEADER {
            return Err(self.corrupt(
                what,
                offset,
                format!("implausible header length {header_len}"),
            ));
        }
        let header = self.read(what, offset + 4, header_len)?;
        let data_len_at = offset + 4 + header_len;
        let data_len = self.read_u32(what, data_len_at)?;
        let end = data_len_at + 4 + data_len;
        if end > limit {
            if end > self.len {
                return Err(BagError::Truncated {
                    path: self.path.to_path_buf(),
                    what: what.to_string(),
                    offset,
                    needed: end - offset,
                    file_len: self.len,
                });
            }
            return Err(self.corrupt(
                what,
                offset,
                format!(
                    "record of {} bytes runs past the end of its section at {limit}",
                    end - offset
                ),
            ));
        }
        Ok((header, end))
    }

    fn corrupt(&self, what: &str, offset: u64, reason: String) -> BagError {
        BagError::Corrupt {
            path: self.path.to_path_buf(),
            what: what.to_string(),
            offset,
            reason,
        }
    }
}

fn field_u32(v: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(v.try_into().ok()?))
}

fn field_u64(v: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(v.try_into().ok()?))
}

impl BagReader {
    /// Open a bag: check its header, read its index section (connections and chunk infos).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path: Arc<Path> = Arc::from(path.as_ref());
        let io = |action, source| BagError::Io {
            path: path.to_path_buf(),
            action,
            source,
        };
        let file = File::open(&path).map_err(|e| io("opening the bag", e))?;
        let len = file
            .metadata()
            .map_err(|e| io("reading the bag's metadata", e))?
            .len();
        let mut probe = Probe {
            file,
            path: path.clone(),
            len,
        };

        let magic_len = (BAG_MAGIC.len() as u64).min(len);
        let magic = probe.read("format line", 0, magic_len)?;
        if magic != BAG_MAGIC {
            let found = String::from_utf8_lossy(&magic).into_owned();
            if found.starts_with("#ROSBAG V") && magic.ends_with(b"\n") {
                return Err(BagError::UnsupportedVersion {
                    path: path.to_path_buf(),
                    version: found.trim_end().to_string(),
                });
            }
            if len < BAG_MAGIC.len() as u64 && BAG_MAGIC.starts_with(&magic) {
                return Err(BagError::Truncated {
                    path: path.to_path_buf(),
                    what: "format line".into(),
                    offset: 0,
                    needed: BAG_MAGIC.len() as u64,
                    file_len: len,
                });
            }
            return Err(BagError::NotABag {
                path: path.to_path_buf(),
                found,
            });
        }

        let header_at = BAG_MAGIC.len() as u64;
        let (header, data_start) = probe.record("bag header record", header_at, len)?;
        let fields =
            parse_fields(&header).map_err(|r| probe.corrupt("bag header record", header_at, r))?;
        let (mut op, mut index_pos, mut conns, mut chunks) = (None, None, None, None);
        for (name, v) in fields {
            match name {
                "op" => op = v.first().copied().filter(|_| v.len() == 1),
                "index_pos" => index_pos = field_u64(v),
                "conn_count" => conns = field_u32(v),
                "chunk_count" => chunks = field_u32(v),
                _ => {}
            }
        }
        let (Some(OP_BAG_HEADER), Some(index_pos), Some(conn_count), Some(chunk_count)) =
            (op, index_pos, conns, chunks)
        else {
            return Err(probe.corrupt(
                "bag header record",
                header_at,
                "needs op=0x03, index_pos (u64), conn_count (u32) and chunk_count (u32)".into(),
            ));
        };
        if index_pos == 0 {
            return Err(BagError::Unindexed {
                path: path.to_path_buf(),
            });
        }
        if index_pos > len {
            return Err(BagError::Truncated {
                path: path.to_path_buf(),
                what: "index section (index_pos from the bag header)".into(),
                offset: index_pos,
                needed: 1,
                file_len: len,
            });
        }
        if index_pos < data_start {
            return Err(probe.corrupt(
                "bag header record",
                header_at,
                format!("index_pos {index_pos} points inside the bag header"),
            ));
        }

        let bag = RosBag::new(&path).map_err(|e| io("mapping the bag", e))?;
        let mut reader = Self {
            path,
            bag,
            file_len: len,
            data_start,
            index_pos,
            header_conn_count: conn_count,
            header_chunk_count: chunk_count,
            connections: BTreeMap::new(),
            chunks: Vec::new(),
        };
        reader.read_index(&mut probe)?;
        Ok(reader)
    }

    fn read_index(&mut self, probe: &mut Probe) -> Result<(), BagError> {
        let mut offset = self.index_pos;
        let mut records = self.bag.index_records();
        while offset < self.file_len {
            let (_, end) = probe.record("index section record", offset, self.file_len)?;
            let rec = match records.next() {
                Some(Ok(rec)) => rec,
                Some(Err(e)) => {
                    return Err(probe.corrupt("index section record", offset, e.to_string()));
                }
                None => {
                    return Err(probe.corrupt(
                        "index section record",
                        offset,
                        "record not parsed by the rosbag crate".into(),
                    ));
                }
            };
            match rec {
                IndexRecord::Connection(c) => {
                    self.connections
                        .insert(c.id, Arc::new(owned_connection(&c)));
                }
                IndexRecord::ChunkInfo(ci) => {
                    if ci.chunk_pos < self.data_start || ci.chunk_pos >= self.index_pos {
                        return Err(probe.corrupt(
                            "chunk info record",
                            offset,
                            format!(
                                "chunk_pos {} outside the chunk section [{}, {})",
                                ci.chunk_pos, self.data_start, self.index_pos
                            ),
                        ));
                    }
                    self.chunks.push(ChunkSummary {
                        pos: ci.chunk_pos,
                        start_time: RosTime::from_nanos(ci.start_time),
                        end_time: RosTime::from_nanos(ci.end_time),
                        counts: ci.entries().map(|e| (e.conn_id, e.count)).collect(),
                    });
                }
                IndexRecord::IndexData(_) => {}
            }
            offset = end;
        }
        Ok(())
    }

    /// The bag's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Connections, by id.
    pub fn connections(&self) -> impl Iterator<Item = &Connection> {
        self.connections.values().map(|c| c.as_ref())
    }

    /// The connection with id `id`.
    pub fn connection(&self, id: u32) -> Option<&Connection> {
        self.connections.get(&id).map(|c| c.as_ref())
    }

    /// Distinct topics, sorted.
    pub fn topics(&self) -> Vec<&str> {
        let mut t: Vec<&str> = self.connections().map(|c| c.topic.as_str()).collect();
        t.sort_unstable();
        t.dedup();
        t
    }

    /// Chunks as listed by the chunk info records.
    pub fn chunks(&self) -> &[ChunkSummary] {
        &self.chunks
    }

    /// `conn_count` and `chunk_count` as the bag header states them.
    pub fn header_counts(&self) -> (u32, u32) {
        (self.header_conn_count, self.header_chunk_count)
    }

    /// Total number of messages according to the chunk infos.
    pub fn message_count(&self) -> u64 {
        self.chunks
            .iter()
            .flat_map(|c| c.counts.iter())
            .map(|&(_, n)| n as u64)
            .sum()
    }

    /// Earliest and latest message time according to the chunk infos (`None` when empty).
    pub fn time_range(&self) -> Option<(RosTime, RosTime)> {
        let start = self.chunks.iter().map(|c| c.start_time).min()?;
        let end = self.chunks.iter().map(|c| c.end_time).max()?;
        Some((start, end))
    }

    /// All messages in file order (chunk by chunk, in recording order within a chunk), streamed:
    /// one chunk is held in memory at a time. After the first error the iterator ends.
    pub fn messages(&self) -> Messages<'_> {
        Messages {
            reader: self,
            probe: None,
            records: self.bag.chunk_records(),
            offset: self.data_start,
            pending: VecDeque::new(),
            connections: self.connections.clone(),
            done: false,
        }
    }

    /// Every message, sorted by record time (stable: ties stay in file order).
    pub fn read_all_sorted(&self) -> Result<Vec<BagMessage>, BagError> {
        let mut all = self.messages().collect::<Result<Vec<_>, _>>()?;
        all.sort_by_key(|m| m.time);
        Ok(all)
    }
}

fn owned_connection(c: &rosbag::record_types::Connection<'_>) -> Connection {
    Connection {
        id: c.id,
        topic: c.topic.to_string(),
        msg_type: c.tp.to_string(),
        md5sum: crate::msgspec::hex(&c.md5sum),
        message_definition: c.message_definition.to_string(),
        callerid: c.caller_id.to_string(),
        latching: c.latching,
    }
}

/// Iterator over a bag's messages; see [`BagReader::messages`].
pub struct Messages<'a> {
    reader: &'a BagReader,
    probe: Option<Probe>,
    records: rosbag::ChunkRecordsIterator<'a>,
    offset: u64,
    pending: VecDeque<BagMessage>,
    connections: BTreeMap<u32, Arc<Connection>>,
    done: bool,
}

impl Messages<'_> {
    fn probe(&mut self) -> Result<&mut Probe, BagError> {
        if self.probe.is_none() {
            let path = self.reader.path.clone();
            let file = File::open(&path).map_err(|source| BagError::Io {
                path: path.to_path_buf(),
                action: "opening the bag",
                source,
            })?;
            self.probe = Some(Probe {
                file,
                path,
                len: self.reader.file_len,
            });
        }
        Ok(self.probe.as_mut().expect("just set"))
    }

    /// Read the next chunk-section record, queueing the messages of a chunk.
    fn advance(&mut self) -> Result<(), BagError> {
        let offset = self.offset;
        let limit = self.reader.index_pos;
        let probe = self.probe()?;
        let (header, end) = probe.record("chunk section record", offset, limit)?;
        let fields = parse_fields(&header)
            .map_err(|r| probe.corrupt("chunk section record header", offset, r))?;
        let op = fields
            .iter()
            .find(|(n, _)| *n == "op")
            .and_then(|(_, v)| v.first().copied());
        if op == Some(OP_CHUNK) {
            let size = fields
                .iter()
                .find(|(n, _)| *n == "size")
                .and_then(|(_, v)| field_u32(v));
            let compression = fields
                .iter()
                .find(|(n, _)| *n == "compression")
                .map(|f| f.1);
            let data_len = end - offset - 8 - header.len() as u64;
            match (compression, size) {
                (Some(b"none"), Some(s)) if s as u64 != data_len => {
                    return Err(probe.corrupt(
                        "chunk record",
                        offset,
                        format!("uncompressed chunk of {data_len} bytes declares size {s}"),
                    ));
                }
                (Some(b"none" | b"bz2" | b"lz4"), Some(s)) if s as u64 > MAX_CHUNK_SIZE => {
                    return Err(probe.corrupt(
                        "chunk record",
                        offset,
                        format!("implausible uncompressed chunk size {s}"),
                    ));
                }
                (Some(b"none" | b"bz2" | b"lz4"), Some(_)) => {}
                (None, _) | (_, None) => {
                    return Err(probe.corrupt(
                        "chunk record",
                        offset,
                        "chunk header needs compression and size fields".into(),
                    ));
                }
                (Some(other), _) => {
                    return Err(probe.corrupt(
                        "chunk record",
                        offset,
                        format!(
                            "unsupported compression {:?}",
                            String::from_utf8_lossy(other)
                        ),
                    ));
                }
            }
        }
        let path = self.reader.path.clone();
        let corrupt = |what: String, reason: String| BagError::Corrupt {
            path: path.to_path_buf(),
            what,
            offset,
            reason,
        };
        match self.records.next() {
            Some(Ok(ChunkRecord::Chunk(chunk))) => {
                for (k, rec) in chunk.messages().enumerate() {
                    match rec {
                        Ok(MessageRecord::Connection(c)) => {
                            self.connections
                                .entry(c.id)
                                .or_insert_with(|| Arc::new(owned_connection(&c)));
                        }
                        Ok(MessageRecord::MessageData(m)) => {
                            let connection = self.connections.get(&m.conn_id).cloned().ok_or(
                                BagError::UnknownConnection {
                                    path: path.to_path_buf(),
                                    chunk_offset: offset,
                                    conn: m.conn_id,
                                },
                            )?;
                            self.pending.push_back(BagMessage {
                                connection,
                                time: RosTime::from_nanos(m.time),
                                data: m.data.to_vec(),
                                path: path.clone(),
                            });
                        }
                        Err(e) => {
                            return Err(corrupt(
                                format!("record #{k} inside the chunk record"),
                                e.to_string(),
                            ));
                        }
                    }
                }
            }
            Some(Ok(ChunkRecord::IndexData(_))) => {}
            Some(Err(e)) => return Err(corrupt("chunk section record".into(), e.to_string())),
            None => {
                return Err(corrupt(
                    "chunk section record".into(),
                    "record not parsed by the rosbag crate".into(),
                ));
            }
        }
        self.offset = end;
        Ok(())
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Some(Ok(m));
            }
            if self.done || self.offset >= self.reader.index_pos {
                return None;
            }
            if let Err(e) = self.advance() {
                self.done = true;
                self.pending.clear();
                return Some(Err(e));
            }
        }
    }
}
