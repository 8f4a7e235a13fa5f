//! A streaming ROS bag v2.0 writer: uncompressed chunks with per-connection index data, chunk
//! infos and connection records in the index section, and the bag header rewritten on finish.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::{
    BAG_HEADER_LENGTH, BAG_MAGIC, BagError, Connection, OP_BAG_HEADER, OP_CHUNK, OP_CHUNK_INFO,
    OP_CONNECTION, OP_INDEX_DATA, OP_MSG_DATA, put_field, put_record, time_bytes,
};
use crate::wire::{RosMessage, RosTime};

/// Chunk size at which the writer flushes a chunk (rosbag's default, 768 KiB).
pub const DEFAULT_CHUNK_THRESHOLD: usize = 768 * 1024;

/// Largest serialized message the writer accepts (a chunk's size must fit in a u32).
pub(super) const MAX_MESSAGE_LEN: usize = u32::MAX as usize - 64 * 1024;

/// Handle of a connection added to a [`BagWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ConnectionId(pub u32);

/// Summary of a chunk already written, for its chunk info record.
#[derive(Debug)]
struct ChunkInfo {
    pos: u64,
    start: RosTime,
    end: RosTime,
    counts: Vec<(u32, u32)>,
}

/// Writes a ROS bag v2.0 file in bounded memory: messages are buffered into the current chunk,
/// which is written out (with its index data) once it exceeds the chunk threshold.
///
/// Call [`BagWriter::finish`] to write the index and the final bag header; a writer dropped
/// without it tries to finish (errors ignored).
#[derive(Debug)]
pub struct BagWriter<W: Write + Seek = BufWriter<File>> {
    out: Option<W>,
    path: PathBuf,
    pos: u64,
    threshold: usize,
    connections: Vec<Connection>,
    /// Whether each connection's record was already written into a chunk.
    conn_in_chunk: Vec<bool>,
    chunk: Vec<u8>,
    chunk_index: BTreeMap<u32, Vec<(RosTime, u32)>>,
    chunk_start: RosTime,
    chunk_end: RosTime,
    chunk_infos: Vec<ChunkInfo>,
    chunk_messages: usize,
    messages: u64,
}

impl BagWriter<BufWriter<File>> {
    /// Create (or truncate) the bag file at `path` and write a provisional header.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, BagError> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| BagError::Io {
            path: path.clone(),
            action: "creating the bag",
            source,
        })?;
        Self::with_label(BufWriter::with_capacity(256 * 1024, file), path)
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// Write a bag into any seekable writer (e.g. `Cursor<Vec<u8>>`), starting at its current
    /// position 0.
    pub fn new(out: W) -> Result<Self, BagError> {
        Self::with_label(out, PathBuf::from("<stream>"))
    }

    fn with_label(out: W, path: PathBuf) -> Result<Self, BagError> {
        let mut w = Self {
            out: Some(out),
            path,
            pos: 0,
            threshold: DEFAULT_CHUNK_THRESHOLD,
            connections: Vec::new(),
            conn_in_chunk: Vec::new(),
            chunk: Vec::new(),
            chunk_index: BTreeMap::new(),
            chunk_start: RosTime::default(),
            chunk_end: RosTime::default(),
            chunk_infos: Vec::new(),
            chunk_messages: 0,
            messages: 0,
        };
        w.emit(BAG_MAGIC)?;
        let header = w.bag_header(0);
        w.emit(&header)?;
        Ok(w)
    }

    /// Set the chunk threshold in bytes (at least 1; small values give many small chunks).
    pub fn with_chunk_threshold(mut self, bytes: usize) -> Self {
        self.threshold = bytes.max(1);
        self
    }

    /// The connections added so far, in id order.
    pub fn connections(&self) -> &[Connection] {
        &self.connections
    }

    /// Messages written so far.
    pub fn message_count(&self) -> u64 {
        self.messages
    }

    /// Add a connection; `md5` must be 32 lowercase hex digits and `msg_type` of the form
    /// `pkg/Type`.
    pub fn add_connection(
        &mut self,
        topic: &str,
        msg_type: &str,
        md5: &str,
        definition: &str,
        latching: bool,
    ) -> Result<ConnectionId, BagError> {
        self.add_connection_full(Connection {
            id: 0,
            topic: topic.to_string(),
            msg_type: msg_type.to_string(),
            md5sum: md5.to_string(),
            message_definition: definition.to_string(),
            callerid: String::new(),
            latching,
        })
    }

    /// Add a connection for message type `T` on `topic`.
    pub fn add_connection_for<T: RosMessage>(
        &mut self,
        topic: &str,
        latching: bool,
    ) -> Result<ConnectionId, BagError> {
        self.add_connection(topic, T::TYPE, T::MD5, T::DEFINITION, latching)
    }

    /// Add a connection with every field given (its `id` is ignored and assigned); an empty
    /// `callerid` is left out of the record.
    pub fn add_connection_full(&mut self, mut conn: Connection) -> Result<ConnectionId, BagError> {
        let bad = |reason: &str| BagError::InvalidConnection {
            path: self.path.clone(),
            topic: conn.topic.clone(),
            reason: reason.to_string(),
        };
        if conn.topic.is_empty() {
            return Err(bad("empty topic"));
        }
        if conn.msg_type.split('/').count() != 2 || conn.msg_type.split('/').any(str::is_empty) {
            return Err(bad("message type must be \"pkg/Type\""));
        }
        if conn.md5sum.len() != 32
            || !conn
                .md5sum
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Err(bad("md5sum must be 32 lowercase hex digits"));
        }
        let id = self.connections.len() as u32;
        conn.id = id;
        self.connections.push(conn);
        self.conn_in_chunk.push(false);
        Ok(ConnectionId(id))
    }

    /// Write one serialized message received at `time` on connection `conn`.
    pub fn write(
        &mut self,
        conn: ConnectionId,
        time: RosTime,
        data: &[u8],
    ) -> Result<(), BagError> {
        let idx = conn.0 as usize;
        if idx >= self.connections.len() {
            return Err(BagError::NoSuchConnection {
                path: self.path.clone(),
                id: conn.0,
            });
        }
        // a chunk's size is a u32: keep every record (and the chunk holding it) inside that
        if data.len() > MAX_MESSAGE_LEN {
            return Err(BagError::MessageTooLarge {
                path: self.path.clone(),
                topic: self.connections[idx].topic.clone(),
                len: data.len(),
            });
        }
        if self.chunk.len() + data.len() > MAX_MESSAGE_LEN {
            self.flush_chunk()?;
        }
        if !self.conn_in_chunk[idx] {
            // like rosbag: a connection record precedes the connection's first message
            let rec = connection_record(&self.connections[idx]);
            self.chunk.extend_from_slice(&rec);
            self.conn_in_chunk[idx] = true;
        }
        let offset = self.chunk.len() as u32;
        let mut header = Vec::with_capacity(32);
        put_field(&mut header, "op", &[OP_MSG_DATA]);
        put_field(&mut header, "conn", &conn.0.to_le_bytes());
        put_field(&mut header, "time", &time_bytes(time));
        put_record(&mut self.chunk, &header, data);

        self.chunk_index
            .entry(conn.0)
            .or_default()
            .push((time, offset));
        if self.chunk_messages == 0 {
            self.chunk_start = time;
            self.chunk_end = time;
        } else {
            self.chunk_start = self.chunk_start.min(time);
            self.chunk_end = self.chunk_end.max(time);
        }
        self.chunk_messages += 1;
        self.messages += 1;
        if self.chunk.len() >= self.threshold {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Serialize `msg` and write it on `conn`, checking that the connection carries `T`.
    pub fn write_message<T: RosMessage>(
        &mut self,
        conn: ConnectionId,
        time: RosTime,
        msg: &T,
    ) -> Result<(), BagError> {
        let c =
            self.connections
                .get(conn.0 as usize)
                .ok_or_else(|| BagError::NoSuchConnection {
                    path: self.path.clone(),
                    id: conn.0,
                })?;
        if c.msg_type != T::TYPE || c.md5sum != T::MD5 {
            return Err(BagError::WrongMessageType {
                path: self.path.clone(),
                topic: c.topic.clone(),
                connection_type: c.msg_type.clone(),
                message_type: T::TYPE,
            });
        }
        self.write(conn, time, &msg.serialize())
    }

    /// Write the current chunk and its index data records, if it holds anything.
    pub fn flush_chunk(&mut self) -> Result<(), BagError> {
        if self.chunk.is_empty() {
            return Ok(());
        }
        let pos = self.pos;
        let mut header = Vec::with_capacity(48);
        put_field(&mut header, "op", &[OP_CHUNK]);
        put_field(&mut header, "compression", b"none");
        put_field(
            &mut header,
            "size",
            &(self.chunk.len() as u32).to_le_bytes(),
        );
        let mut rec = Vec::with_capacity(header.len() + 8);
        rec.extend_from_slice(&(header.len() as u32).to_le_bytes());
        rec.extend_from_slice(&header);
        rec.extend_from_slice(&(self.chunk.len() as u32).to_le_bytes());
        self.emit(&rec)?;
        let chunk = std::mem::take(&mut self.chunk);
        self.emit(&chunk)?;
        self.chunk = chunk;
        self.chunk.clear();

        let mut counts = Vec::with_capacity(self.chunk_index.len());
        let mut index = Vec::new();
        for (conn, entries) in &self.chunk_index {
            let mut header = Vec::with_capacity(48);
            put_field(&mut header, "op", &[OP_INDEX_DATA]);
            put_field(&mut header, "ver", &1u32.to_le_bytes());
            put_field(&mut header, "conn", &conn.to_le_bytes());
            put_field(&mut header, "count", &(entries.len() as u32).to_le_bytes());
            let mut data = Vec::with_capacity(entries.len() * 12);
            for (t, off) in entries {
                data.extend_from_slice(&time_bytes(*t));
                data.extend_from_slice(&off.to_le_bytes());
            }
            put_record(&mut index, &header, &data);
            counts.push((*conn, entries.len() as u32));
        }
        self.emit(&index)?;
        self.chunk_infos.push(ChunkInfo {
            pos,
            start: self.chunk_start,
            end: self.chunk_end,
            counts,
        });
        self.chunk_index.clear();
        self.chunk_messages = 0;
        Ok(())
    }

    /// Flush the last chunk, write the index section and the final bag header, and return the
    /// underlying writer (flushed).
    pub fn finish(mut self) -> Result<W, BagError> {
        let result = self.finish_inner();
        // taken even on error, so that Drop does not try a second time
        let out = self.out.take().expect("writer present until finish");
        result.map(|()| out)
    }

    fn finish_inner(&mut self) -> Result<(), BagError> {
        self.flush_chunk()?;
        let index_pos = self.pos;
        let mut buf = Vec::new();
        for c in &self.connections {
            buf.extend_from_slice(&connection_record(c));
        }
        for info in &self.chunk_infos {
            let mut header = Vec::with_capacity(96);
            put_field(&mut header, "op", &[OP_CHUNK_INFO]);
            put_field(&mut header, "ver", &1u32.to_le_bytes());
            put_field(&mut header, "chunk_pos", &info.pos.to_le_bytes());
            put_field(&mut header, "start_time", &time_bytes(info.start));
            put_field(&mut header, "end_time", &time_bytes(info.end));
            put_field(
                &mut header,
                "count",
                &(info.counts.len() as u32).to_le_bytes(),
            );
            let mut data = Vec::with_capacity(info.counts.len() * 8);
            for (conn, n) in &info.counts {
                data.extend_from_slice(&conn.to_le_bytes());
                data.extend_from_slice(&n.to_le_bytes());
            }
            put_record(&mut buf, &header, &data);
        }
        self.emit(&buf)?;
        let header = self.bag_header(index_pos);
        let path = self.path.clone();
        let io = |action: &'static str| {
            let path = path.clone();
            move |source| BagError::Io {
                path,
                action,
                source,
            }
        };
        let out = self.out.as_mut().expect("writer present until finish");
        out.seek(SeekFrom::Start(BAG_MAGIC.len() as u64))
            .map_err(io("seeking to the bag header"))?;
        out.write_all(&header)
            .map_err(io("rewriting the bag header"))?;
        out.seek(SeekFrom::Start(self.pos))
            .map_err(io("seeking to the end"))?;
        out.flush().map_err(io("flushing"))?;
        Ok(())
    }

    /// The bag header record with `index_pos` and the current counts, padded to 4096 bytes.
    fn bag_header(&self, index_pos: u64) -> Vec<u8> {
        let mut header = Vec::with_capacity(64);
        put_field(&mut header, "op", &[OP_BAG_HEADER]);
        put_field(&mut header, "index_pos", &index_pos.to_le_bytes());
        put_field(
            &mut header,
            "conn_count",
            &(self.connections.len() as u32).to_le_bytes(),
        );
        put_field(
            &mut header,
            "chunk_count",
            &(self.chunk_infos.len() as u32).to_le_bytes(),
        );
        let padding = vec![b' '; BAG_HEADER_LENGTH - header.len()];
        let mut rec = Vec::with_capacity(BAG_HEADER_LENGTH + 8);
        put_record(&mut rec, &header, &padding);
        rec
    }

    fn emit(&mut self, bytes: &[u8]) -> Result<(), BagError> {
        let out = self.out.as_mut().expect("writer present until finish");
        out.write_all(bytes).map_err(|source| BagError::Io {
            path: self.path.clone(),
            action: "writing the bag",
            source,
        })?;
        self.pos += bytes.len() as u64;
        Ok(())
    }
}

impl<W: Write + Seek> Drop for BagWriter<W> {
    fn drop(&mut self) {
        if self.out.is_some() {
            let _ = self.finish_inner();
        }
    }
}

/// A connection record (op 0x07): header `op, conn, topic`; data: the connection header fields.
fn connection_record(c: &Connection) -> Vec<u8> {
    let mut header = Vec::with_capacity(32 + c.topic.len());
    put_field(&mut header, "op", &[OP_CONNECTION]);
    put_field(&mut header, "conn", &c.id.to_le_bytes());
    put_field(&mut header, "topic", c.topic.as_bytes());
    let mut data = Vec::with_capacity(c.message_definition.len() + 128);
    put_field(&mut data, "topic", c.topic.as_bytes());
    put_field(&mut data, "type", c.msg_type.as_bytes());
    put_field(&mut data, "md5sum", c.md5sum.as_bytes());
    put_field(
        &mut data,
        "message_definition",
        c.message_definition.as_bytes(),
    );
    if !c.callerid.is_empty() {
        put_field(&mut data, "callerid", c.callerid.as_bytes());
    }
    if c.latching {
        put_field(&mut data, "latching", b"1");
    }
    let mut rec = Vec::with_capacity(header.len() + data.len() + 8);
    put_record(&mut rec, &header, &data);
    rec
}
