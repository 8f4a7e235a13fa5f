//! Reading ROS bag v2.0 files, hardened: the bag header and every record's extent are checked
//! against the file before anything is parsed, so truncated or corrupted bags give an error
//! naming the file and the record offset, never a panic.
//!
//! The file is read with ordinary positioned reads, one record (at most one chunk) at a time,
//! never memory-mapped: a bag that is truncated or rewritten while it is being read gives a
//! [`BagError::Truncated`] (or a corruption error), not a `SIGBUS`. Records are parsed here;
//! only the decompression of `bz2` and `lz4` chunks is left to the `rosbag` crate, which is
//! handed a private copy of the one chunk (see [`decompress_chunk`]).

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use super::{
    BAG_MAGIC, BagError, Connection, OP_BAG_HEADER, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION,
    OP_INDEX_DATA, OP_MSG_DATA, parse_fields, put_field, put_record,
};
use crate::wire::{RosMessage, RosTime};

/// Largest record header accepted (real headers are tens of bytes; connection topics included).
const MAX_RECORD_HEADER: u64 = 1 << 20;
/// Largest uncompressed chunk accepted (rosbag's default chunk is 768 KiB; a chunk holding one
/// huge message can be larger).
const MAX_CHUNK_SIZE: u64 = 1 << 30;
/// Largest record read whole outside a chunk (connection, chunk info and index data records).
const MAX_INDEX_RECORD: u64 = 256 << 20;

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
    /// Record time (when the recorder received it; handled as nanoseconds, so a
    /// non-normalized `nsec >= 1e9` comes back normalized).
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

/// Where the bytes come from: the open file (positioned reads) or a buffer.
enum Data {
    File(Mutex<File>),
    Memory(Arc<[u8]>),
}

/// The bag's bytes, with the length they had at open time; every read is checked against it.
struct Source {
    data: Data,
    path: Arc<Path>,
    len: u64,
}

impl Source {
    fn truncated(&self, what: &str, offset: u64, needed: u64, file_len: u64) -> BagError {
        BagError::Truncated {
            path: self.path.to_path_buf(),
            what: what.to_string(),
            offset,
            needed,
            file_len,
        }
    }

    fn corrupt(&self, what: &str, offset: u64, reason: String) -> BagError {
        BagError::Corrupt {
            path: self.path.to_path_buf(),
            what: what.to_string(),
            offset,
            reason,
        }
    }

    /// `n` bytes at `offset`.
    fn read(&self, what: &str, offset: u64, n: u64) -> Result<Vec<u8>, BagError> {
        if offset.saturating_add(n) > self.len {
            return Err(self.truncated(what, offset, n, self.len));
        }
        match &self.data {
            Data::Memory(m) => Ok(m[offset as usize..(offset + n) as usize].to_vec()),
            Data::File(f) => {
                let io = |source| BagError::Io {
                    path: self.path.to_path_buf(),
                    action: "reading the bag",
                    source,
                };
                let mut file = f.lock().unwrap_or_else(|p| p.into_inner());
                file.seek(SeekFrom::Start(offset)).map_err(io)?;
                // Grow with the data rather than trusting `n` with one allocation.
                let mut buf = Vec::with_capacity(n.min(1 << 20) as usize);
                let got = (&mut *file).take(n).read_to_end(&mut buf).map_err(io)?;
                if (got as u64) < n {
                    // The file shrank since it was opened (someone is rewriting it).
                    let now = file.metadata().map_or(offset + got as u64, |m| m.len());
                    return Err(self.truncated(
                        &format!("{what} (the file shrank while it was being read)"),
                        offset,
                        n,
                        now,
                    ));
                }
                Ok(buf)
            }
        }
    }

    fn read_u32(&self, what: &str, offset: u64) -> Result<u64, BagError> {
        let b = self.read(what, offset, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64)
    }

    /// Check the record at `offset` lies inside `[offset, limit)`; return its header, where its
    /// data starts and how long it is.
    fn record(&self, what: &str, offset: u64, limit: u64) -> Result<Record, BagError> {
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
                return Err(self.truncated(what, offset, end - offset, self.len));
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
        Ok(Record {
            offset,
            header,
            data_at: data_len_at + 4,
            data_len,
            end,
        })
    }

    /// The data of `rec`, refused above `limit` bytes.
    fn data(&self, what: &str, rec: &Record, limit: u64) -> Result<Vec<u8>, BagError> {
        if rec.data_len > limit {
            return Err(self.corrupt(
                what,
                rec.offset,
                format!("implausible record data length {}", rec.data_len),
            ));
        }
        self.read(what, rec.data_at, rec.data_len)
    }
}

/// A record's header and the extent of its data, in the file.
struct Record {
    offset: u64,
    header: Vec<u8>,
    data_at: u64,
    data_len: u64,
    end: u64,
}

fn field_u32(v: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(v.try_into().ok()?))
}

fn field_u64(v: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(v.try_into().ok()?))
}

/// A `time` header value (sec, nsec as u32 LE) as nanoseconds (cannot overflow a u64).
fn field_time(v: &[u8]) -> Option<u64> {
    let sec = field_u32(v.get(..4)?)? as u64;
    let nsec = field_u32(v.get(4..)?)? as u64;
    Some(sec * 1_000_000_000 + nsec)
}

/// Header fields by name: `Err` for a malformed header or a field given twice.
fn fields_of(header: &[u8]) -> Result<BTreeMap<&str, &[u8]>, String> {
    let mut out = BTreeMap::new();
    for (name, value) in parse_fields(header)? {
        if out.insert(name, value).is_some() {
            return Err(format!("header field `{name}` appears twice"));
        }
    }
    Ok(out)
}

/// The record's `op` (one byte), if it has one.
fn op_of(fields: &BTreeMap<&str, &[u8]>) -> Option<u8> {
    fields
        .get("op")
        .and_then(|v| if v.len() == 1 { Some(v[0]) } else { None })
}

fn need<'f>(fields: &BTreeMap<&str, &'f [u8]>, name: &str) -> Result<&'f [u8], String> {
    fields
        .get(name)
        .copied()
        .ok_or_else(|| format!("header has no `{name}` field"))
}

fn need_u32(fields: &BTreeMap<&str, &[u8]>, name: &str) -> Result<u32, String> {
    field_u32(need(fields, name)?).ok_or_else(|| format!("`{name}` is not a u32"))
}

fn text<'a>(v: &'a [u8], name: &str) -> Result<&'a str, String> {
    std::str::from_utf8(v).map_err(|_| format!("`{name}` is not UTF-8"))
}

/// A connection record (header and data already read).
fn parse_connection(header: &BTreeMap<&str, &[u8]>, data: &[u8]) -> Result<Connection, String> {
    let id = need_u32(header, "conn")?;
    let storage_topic = text(need(header, "topic")?, "topic")?;
    let fields = fields_of(data).map_err(|e| format!("connection header: {e}"))?;
    let md5sum = text(need(&fields, "md5sum")?, "md5sum")?;
    if md5sum.len() != 32
        || !md5sum
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    {
        return Err(format!("md5sum {md5sum:?} is not 32 lowercase hex digits"));
    }
    let latching = match fields.get("latching").copied() {
        None | Some(b"0") | Some(b"") => false,
        Some(b"1") => true,
        Some(other) => {
            return Err(format!(
                "latching is {:?}, not 0 or 1",
                String::from_utf8_lossy(other)
            ));
        }
    };
    let topic = match fields.get("topic") {
        Some(t) => text(t, "topic")?,
        None => storage_topic,
    };
    Ok(Connection {
        id,
        topic: topic.to_string(),
        msg_type: text(need(&fields, "type")?, "type")?.to_string(),
        md5sum: md5sum.to_string(),
        message_definition: text(need(&fields, "message_definition")?, "message_definition")?
            .to_string(),
        callerid: match fields.get("callerid") {
            Some(c) => text(c, "callerid")?.to_string(),
            None => String::new(),
        },
        latching,
    })
}

/// A chunk info record (header and data already read).
fn parse_chunk_info(header: &BTreeMap<&str, &[u8]>, data: &[u8]) -> Result<ChunkSummary, String> {
    let ver = need_u32(header, "ver")?;
    if ver != 1 {
        return Err(format!("chunk info version {ver} (only 1 is known)"));
    }
    let pos = field_u64(need(header, "chunk_pos")?).ok_or("`chunk_pos` is not a u64")?;
    let start = field_time(need(header, "start_time")?).ok_or("`start_time` is not a time")?;
    let end = field_time(need(header, "end_time")?).ok_or("`end_time` is not a time")?;
    let count = need_u32(header, "count")?;
    if !data.len().is_multiple_of(8) || (data.len() / 8) as u64 != count as u64 {
        return Err(format!(
            "{} bytes of entries for a count of {count} (8 bytes each)",
            data.len()
        ));
    }
    let counts = data
        .chunks_exact(8)
        .map(|e| {
            (
                u32::from_le_bytes([e[0], e[1], e[2], e[3]]),
                u32::from_le_bytes([e[4], e[5], e[6], e[7]]),
            )
        })
        .collect();
    Ok(ChunkSummary {
        pos,
        start_time: RosTime::from_nanos(start),
        end_time: RosTime::from_nanos(end),
        counts,
    })
}

/// One record inside a chunk.
enum ChunkItem {
    Connection(Connection),
    Message { conn: u32, time: u64, data: Vec<u8> },
}

/// Split a `u32` length and that many bytes off the front of `d`.
fn take_sized<'a>(d: &mut &'a [u8], what: &str) -> Result<&'a [u8], String> {
    let s: &'a [u8] = d;
    let Some(b) = s.get(..4) else {
        return Err(format!(
            "{} stray bytes instead of a {what} length",
            s.len()
        ));
    };
    let n = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
    let rest = &s[4..];
    if n > rest.len() {
        return Err(format!(
            "{what} of {n} bytes, only {} left in the chunk",
            rest.len()
        ));
    }
    let (out, rest) = rest.split_at(n);
    *d = rest;
    Ok(out)
}

/// Parse the records of an uncompressed chunk; an error gives the record's number.
fn parse_chunk_records(mut data: &[u8]) -> Result<Vec<ChunkItem>, (usize, String)> {
    let mut out = Vec::new();
    let mut k = 0;
    while !data.is_empty() {
        let bad = |why: String| (k, why);
        let header = take_sized(&mut data, "record header").map_err(bad)?;
        let body = take_sized(&mut data, "record data").map_err(bad)?;
        let fields = fields_of(header).map_err(bad)?;
        match op_of(&fields) {
            Some(OP_CONNECTION) => {
                out.push(ChunkItem::Connection(
                    parse_connection(&fields, body).map_err(bad)?,
                ));
            }
            Some(OP_MSG_DATA) => {
                let conn = need_u32(&fields, "conn").map_err(bad)?;
                let time = field_time(need(&fields, "time").map_err(bad)?)
                    .ok_or_else(|| bad("`time` is not a time".into()))?;
                out.push(ChunkItem::Message {
                    conn,
                    time,
                    data: body.to_vec(),
                });
            }
            Some(op) => return Err(bad(format!("unexpected record op {op:#04x} in a chunk"))),
            None => return Err(bad("record without a one-byte `op` field".into())),
        }
        k += 1;
    }
    Ok(out)
}

/// Decompress a `bz2` or `lz4` chunk with the `rosbag` crate, which only reads files: the chunk
/// record is staged as a one-chunk bag in a private temporary file (removed at once), so a
/// change to the bag being read can never reach the crate's memory map.
fn decompress_chunk(
    path: &Path,
    header: &[u8],
    data: &[u8],
) -> Result<Result<Vec<ChunkItem>, String>, BagError> {
    static STAGED: AtomicU64 = AtomicU64::new(0);

    /// Removes the staged file when dropped.
    struct Staged(PathBuf);
    impl Drop for Staged {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }

    let io = |source| BagError::Io {
        path: path.to_path_buf(),
        action: "staging a compressed chunk for decompression",
        source,
    };
    // The index section starts right after the chunk: the crate sees one chunk and no index.
    let bag_header = |index_pos: u64| {
        let mut h = Vec::with_capacity(64);
        put_field(&mut h, "op", &[OP_BAG_HEADER]);
        put_field(&mut h, "index_pos", &index_pos.to_le_bytes());
        put_field(&mut h, "conn_count", &0u32.to_le_bytes());
        put_field(&mut h, "chunk_count", &1u32.to_le_bytes());
        h
    };
    let header_len = 4 + bag_header(0).len() + 4;
    let index_pos = (BAG_MAGIC.len() + header_len + 4 + header.len() + 4 + data.len()) as u64;
    let mut file = Vec::with_capacity(index_pos as usize);
    file.extend_from_slice(BAG_MAGIC);
    put_record(&mut file, &bag_header(index_pos), &[]);
    put_record(&mut file, header, data);
    debug_assert_eq!(file.len() as u64, index_pos);

    let dir = std::env::temp_dir();
    let (staged, mut out) = loop {
        let n = STAGED.fetch_add(1, Ordering::Relaxed);
        let p = dir.join(format!(".umbrella-chunk-{}-{n}.bag", std::process::id()));
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
        match opts.open(&p) {
            Ok(f) => break (Staged(p), f),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(io(e)),
        }
    };
    std::io::Write::write_all(&mut out, &file).map_err(io)?;
    drop(out);
    let bag = rosbag::RosBag::new(&staged.0).map_err(io)?;
    let mut items = Vec::new();
    let result = match bag.chunk_records().next() {
        Some(Ok(rosbag::ChunkRecord::Chunk(chunk))) => {
            let mut r = Ok(());
            for (k, rec) in chunk.messages().enumerate() {
                match rec {
                    Ok(rosbag::MessageRecord::Connection(c)) => {
                        items.push(ChunkItem::Connection(owned_connection(&c)));
                    }
                    Ok(rosbag::MessageRecord::MessageData(m)) => items.push(ChunkItem::Message {
                        conn: m.conn_id,
                        time: m.time,
                        data: m.data.to_vec(),
                    }),
                    Err(e) => {
                        r = Err(format!("record #{k} inside the chunk: {e}"));
                        break;
                    }
                }
            }
            r
        }
        Some(Ok(_)) => Err("not a chunk".to_string()),
        Some(Err(e)) => Err(e.to_string()),
        None => Err("record not parsed by the rosbag crate".to_string()),
    };
    drop(bag);
    drop(staged);
    Ok(result.map(|()| items))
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

/// An open, indexed ROS bag v2.0 file.
pub struct BagReader {
    source: Source,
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
            .field("path", &self.source.path)
            .field("file_len", &self.source.len)
            .field("index_pos", &self.index_pos)
            .field("connections", &self.connections.len())
            .field("chunks", &self.chunks.len())
            .finish()
    }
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
        Self::from_source(Source {
            data: Data::File(Mutex::new(file)),
            path,
            len,
        })
    }

    /// Read a bag held in memory; `name` stands for the file in errors.
    pub fn from_bytes(
        name: impl AsRef<Path>,
        bytes: impl Into<Arc<[u8]>>,
    ) -> Result<Self, BagError> {
        let bytes = bytes.into();
        Self::from_source(Source {
            len: bytes.len() as u64,
            data: Data::Memory(bytes),
            path: Arc::from(name.as_ref()),
        })
    }

    fn from_source(source: Source) -> Result<Self, BagError> {
        let path = source.path.clone();
        let len = source.len;
        let magic_len = (BAG_MAGIC.len() as u64).min(len);
        let magic = source.read("format line", 0, magic_len)?;
        if magic != BAG_MAGIC {
            let found = String::from_utf8_lossy(&magic).into_owned();
            if found.starts_with("#ROSBAG V") && magic.ends_with(b"\n") {
                return Err(BagError::UnsupportedVersion {
                    path: path.to_path_buf(),
                    version: found.trim_end().to_string(),
                });
            }
            if len < BAG_MAGIC.len() as u64 && BAG_MAGIC.starts_with(&magic) {
                return Err(source.truncated("format line", 0, BAG_MAGIC.len() as u64, len));
            }
            return Err(BagError::NotABag {
                path: path.to_path_buf(),
                found,
            });
        }

        let header_at = BAG_MAGIC.len() as u64;
        let what = "bag header record";
        let rec = source.record(what, header_at, len)?;
        let data_start = rec.end;
        let fields = parse_fields(&rec.header).map_err(|r| source.corrupt(what, header_at, r))?;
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
            return Err(source.corrupt(
                what,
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
            return Err(source.truncated(
                "index section (index_pos from the bag header)",
                index_pos,
                1,
                len,
            ));
        }
        if index_pos < data_start {
            return Err(source.corrupt(
                what,
                header_at,
                format!("index_pos {index_pos} points inside the bag header"),
            ));
        }

        let mut reader = Self {
            source,
            data_start,
            index_pos,
            header_conn_count: conn_count,
            header_chunk_count: chunk_count,
            connections: BTreeMap::new(),
            chunks: Vec::new(),
        };
        reader.read_index()?;
        Ok(reader)
    }

    fn read_index(&mut self) -> Result<(), BagError> {
        let src = &self.source;
        let mut offset = self.index_pos;
        while offset < src.len {
            let what = "index section record";
            let rec = src.record(what, offset, src.len)?;
            let fields = fields_of(&rec.header).map_err(|r| src.corrupt(what, offset, r))?;
            match op_of(&fields) {
                Some(OP_CONNECTION) => {
                    let what = "connection record";
                    let data = src.data(what, &rec, MAX_INDEX_RECORD)?;
                    let c = parse_connection(&fields, &data)
                        .map_err(|r| src.corrupt(what, offset, r))?;
                    self.connections.insert(c.id, Arc::new(c));
                }
                Some(OP_CHUNK_INFO) => {
                    let what = "chunk info record";
                    let data = src.data(what, &rec, MAX_INDEX_RECORD)?;
                    let ci = parse_chunk_info(&fields, &data)
                        .map_err(|r| src.corrupt(what, offset, r))?;
                    if ci.pos < self.data_start || ci.pos >= self.index_pos {
                        return Err(src.corrupt(
                            what,
                            offset,
                            format!(
                                "chunk_pos {} outside the chunk section [{}, {})",
                                ci.pos, self.data_start, self.index_pos
                            ),
                        ));
                    }
                    self.chunks.push(ci);
                }
                Some(OP_INDEX_DATA) => {}
                Some(op) => {
                    return Err(src.corrupt(
                        what,
                        offset,
                        format!("unexpected record op {op:#04x} in the index section"),
                    ));
                }
                None => {
                    return Err(src.corrupt(
                        what,
                        offset,
                        "record without a one-byte `op` field".into(),
                    ));
                }
            }
            offset = rec.end;
        }
        Ok(())
    }

    /// The bag's path.
    pub fn path(&self) -> &Path {
        &self.source.path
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

/// Iterator over a bag's messages; see [`BagReader::messages`].
pub struct Messages<'a> {
    reader: &'a BagReader,
    offset: u64,
    pending: VecDeque<BagMessage>,
    connections: BTreeMap<u32, Arc<Connection>>,
    done: bool,
}

impl Messages<'_> {
    /// Read the next chunk-section record, queueing the messages of a chunk.
    fn advance(&mut self) -> Result<(), BagError> {
        let offset = self.offset;
        let reader = self.reader;
        let src = &reader.source;
        let rec = src.record("chunk section record", offset, reader.index_pos)?;
        let fields = fields_of(&rec.header)
            .map_err(|r| src.corrupt("chunk section record header", offset, r))?;
        match op_of(&fields) {
            Some(OP_CHUNK) => self.chunk(&rec, &fields)?,
            Some(OP_INDEX_DATA) => {}
            Some(op) => {
                return Err(src.corrupt(
                    "chunk section record",
                    offset,
                    format!("unexpected record op {op:#04x} in the chunk section"),
                ));
            }
            None => {
                return Err(src.corrupt(
                    "chunk section record",
                    offset,
                    "record without a one-byte `op` field".into(),
                ));
            }
        }
        self.offset = rec.end;
        Ok(())
    }

    fn chunk(&mut self, rec: &Record, fields: &BTreeMap<&str, &[u8]>) -> Result<(), BagError> {
        let reader = self.reader;
        let src = &reader.source;
        let offset = rec.offset;
        let what = "chunk record";
        let size = fields.get("size").and_then(|v| field_u32(v));
        let compression = fields.get("compression").copied();
        let data_len = rec.data_len;
        match (compression, size) {
            (Some(b"none"), Some(s)) if s as u64 != data_len => {
                return Err(src.corrupt(
                    what,
                    offset,
                    format!("uncompressed chunk of {data_len} bytes declares size {s}"),
                ));
            }
            (Some(b"none" | b"bz2" | b"lz4"), Some(s)) if s as u64 > MAX_CHUNK_SIZE => {
                return Err(src.corrupt(
                    what,
                    offset,
                    format!("implausible uncompressed chunk size {s}"),
                ));
            }
            (Some(b"none" | b"bz2" | b"lz4"), Some(_)) => {}
            (None, _) | (_, None) => {
                return Err(src.corrupt(
                    what,
                    offset,
                    "chunk header needs compression and size fields".into(),
                ));
            }
            (Some(other), _) => {
                return Err(src.corrupt(
                    what,
                    offset,
                    format!(
                        "unsupported compression {:?}",
                        String::from_utf8_lossy(other)
                    ),
                ));
            }
        }
        let data = src.data(what, rec, u32::MAX as u64)?;
        let items = if compression == Some(b"none") {
            parse_chunk_records(&data).map_err(|(k, reason)| {
                src.corrupt(
                    &format!("record #{k} inside the chunk record"),
                    offset,
                    reason,
                )
            })?
        } else {
            decompress_chunk(&src.path, &rec.header, &data)?
                .map_err(|reason| src.corrupt(what, offset, reason))?
        };
        let path = &src.path;
        for item in items {
            match item {
                ChunkItem::Connection(c) => {
                    self.connections.entry(c.id).or_insert_with(|| Arc::new(c));
                }
                ChunkItem::Message { conn, time, data } => {
                    let connection = self.connections.get(&conn).cloned().ok_or(
                        BagError::UnknownConnection {
                            path: path.to_path_buf(),
                            chunk_offset: offset,
                            conn,
                        },
                    )?;
                    self.pending.push_back(BagMessage {
                        connection,
                        time: RosTime::from_nanos(time),
                        data,
                        path: path.clone(),
                    });
                }
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::BagWriter;
    use crate::msgs::geometry_msgs::PoseStamped;

    fn write_bag(path: &Path, messages: u32) {
        let mut w = BagWriter::create(path).unwrap().with_chunk_threshold(4096);
        let c = w
            .add_connection_for::<PoseStamped>("/a/pose", false)
            .unwrap();
        for i in 0..messages {
            let mut m = PoseStamped::default();
            m.header.stamp = RosTime::new(i, 0);
            m.header.frame_id = "world".repeat(10);
            m.pose.position.x = i as f64;
            w.write_message(c, m.header.stamp, &m).unwrap();
        }
        w.finish().unwrap();
    }

    /// A bag cut short while it is being read gives an error naming the file, never a signal
    /// (a memory-mapped reader dies of SIGBUS here, taking the test process with it).
    #[test]
    fn bag_truncated_after_open_is_an_error_not_a_signal() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shrinking.bag");
        write_bag(&path, 400);
        let reader = BagReader::open(&path).unwrap();
        assert!(reader.chunks().len() > 10, "{reader:?}");
        let second = reader.chunks()[1].pos;
        let mut messages = reader.messages();
        let first = messages.next().unwrap().unwrap();
        assert_eq!(first.decode::<PoseStamped>().unwrap().pose.position.x, 0.0);
        // Cut the file inside the second chunk, and zero what is left of it.
        let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(second + 100).unwrap();
        drop(f);
        let rest: Vec<_> = messages.collect();
        let err = rest
            .iter()
            .find_map(|r| r.as_ref().err())
            .expect("reading past the cut must fail");
        assert!(matches!(err, BagError::Truncated { .. }), "{err}");
        let text = err.to_string();
        assert!(
            text.contains("shrinking.bag") && text.contains("shrank"),
            "{text}"
        );
        // A fresh iterator over the same reader fails the same way.
        assert!(reader.messages().any(|r| r.is_err()));
        // Cut to nothing: still errors.
        std::fs::File::create(&path).unwrap();
        assert!(reader.messages().any(|r| r.is_err()));
        assert!(BagReader::open(&path).is_err());
    }

    #[test]
    fn reads_from_memory_like_from_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.bag");
        write_bag(&path, 50);
        let bytes = std::fs::read(&path).unwrap();
        let file = BagReader::open(&path).unwrap();
        let mem = BagReader::from_bytes("mem.bag", bytes.clone()).unwrap();
        assert_eq!(file.chunks(), mem.chunks());
        assert_eq!(
            file.connections().collect::<Vec<_>>(),
            mem.connections().collect::<Vec<_>>()
        );
        let a: Vec<_> = file.messages().map(|m| m.unwrap().data).collect();
        let b: Vec<_> = mem.messages().map(|m| m.unwrap().data).collect();
        assert_eq!(a.len(), 50);
        assert_eq!(a, b);
        let err = BagReader::from_bytes("mem.bag", bytes[..bytes.len() - 3].to_vec()).unwrap_err();
        assert!(err.to_string().contains("mem.bag"), "{err}");
    }
}
