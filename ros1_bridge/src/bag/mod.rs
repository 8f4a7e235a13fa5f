//! ROS bag format v2.0: a streaming chunked writer, a reader on top of the `rosbag` crate, and
//! pose extraction for replay and training-data import.
//!
//! Layout (ros_comm `tools/rosbag` FORMATS): the line `#ROSBAG V2.0\n`, then records. A record is
//! `u32 header_len, header, u32 data_len, data`; the header is a list of `u32 len, name=value`
//! fields, one of them `op`:
//!
//! | op   | record      | header fields                                  | data                      |
//! |------|-------------|------------------------------------------------|---------------------------|
//! | 0x03 | bag header  | index_pos u64, conn_count u32, chunk_count u32 | spaces (padded to 4096)   |
//! | 0x05 | chunk       | compression ("none"/"bz2"/"lz4"), size u32     | connection + message recs |
//! | 0x04 | index data  | ver=1 u32, conn u32, count u32                 | count × (time, offset u32)|
//! | 0x07 | connection  | conn u32, topic                                | topic/type/md5sum/... hdr |
//! | 0x02 | message     | conn u32, time (sec u32, nsec u32)             | serialized message        |
//! | 0x06 | chunk info  | ver=1, chunk_pos u64, start/end time, count    | count × (conn, msg count) |
//!
//! Each chunk is followed by one index data record per connection with messages in it; the index
//! section at `index_pos` holds every connection record then one chunk info record per chunk.

#[cfg(feature = "link")]
mod import;
mod poses;
mod reader;
#[cfg(feature = "link")]
mod recording;
#[cfg(feature = "link")]
mod replay;
mod writer;

use std::path::PathBuf;

pub use poses::{PoseSample, PoseTimeSource, read_pose_samples, read_pose_samples_with};
pub use reader::{BagMessage, BagReader, ChunkSummary, Messages};
pub use writer::{BagWriter, ConnectionId, DEFAULT_CHUNK_THRESHOLD};

#[cfg(feature = "link")]
pub use import::{ImportOptions, TargetData, import_datasets};
#[cfg(feature = "link")]
pub use recording::{
    BAG_EPOCH, BagRecordOptions, BagRecorder, BagRecordingLink, BagStats, DispatchStep,
    RUN_INFO_FORMAT, RUN_INFO_TOPIC, StringMsg, TopicNames, VRPN_POSE_TOPIC, step_of, topic_for,
};
#[cfg(feature = "link")]
pub use replay::{
    BagLink, BagLinkConfig, BagReplayCheck, BagRunError, read_dispatch_steps, read_run_info,
};

use crate::wire::{RosDecodeError, RosTime};

/// The first line of every v2.0 bag.
pub const BAG_MAGIC: &[u8] = b"#ROSBAG V2.0\n";
/// Size the bag header record is padded to (header plus padding), as rosbag does.
pub const BAG_HEADER_LENGTH: usize = 4096;

pub(crate) const OP_MSG_DATA: u8 = 0x02;
pub(crate) const OP_BAG_HEADER: u8 = 0x03;
pub(crate) const OP_INDEX_DATA: u8 = 0x04;
pub(crate) const OP_CHUNK: u8 = 0x05;
pub(crate) const OP_CHUNK_INFO: u8 = 0x06;
pub(crate) const OP_CONNECTION: u8 = 0x07;

/// One connection (topic + type) of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Connection {
    /// Connection id, unique in the bag.
    pub id: u32,
    /// Topic the messages were recorded on.
    pub topic: String,
    /// Message type, `pkg/Type`.
    pub msg_type: String,
    /// md5sum of the type, 32 lowercase hex digits.
    pub md5sum: String,
    /// Full message definition.
    pub message_definition: String,
    /// Node that published (may be empty).
    pub callerid: String,
    /// Whether the publisher was latching.
    pub latching: bool,
}

/// Errors of the bag writer and reader; each names the file and, where known, the byte offset.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// Reading or writing the file failed.
    #[error("{path}: I/O error while {action}: {source}")]
    Io {
        /// The bag.
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with `#ROSBAG V2.0`.
    #[error("{path}: not a ROS bag v2.0 file (starts with {found:?})")]
    NotABag {
        /// The file.
        path: PathBuf,
        /// Its first bytes.
        found: String,
    },
    /// A bag of another format version (1.2 bags are not supported).
    #[error("{path}: unsupported bag format {version:?} (only V2.0 is supported)")]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// Version line found.
        version: String,
    },
    /// The bag header says there is no index (the recorder did not close it).
    #[error(
        "{path}: bag is not indexed (index_pos = 0: the writer did not finish it); run `rosbag reindex`"
    )]
    Unindexed {
        /// The file.
        path: PathBuf,
    },
    /// The file ends in the middle of something.
    #[error(
        "{path}: truncated: {what} at offset {offset} needs {needed} bytes but the file has {file_len}"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// What was being read.
        what: String,
        /// Where it starts.
        offset: u64,
        /// Bytes it needs from `offset`.
        needed: u64,
        /// File length.
        file_len: u64,
    },
    /// A record is malformed.
    #[error("{path}: corrupt {what} at offset {offset}: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Which record (or part of it).
        what: String,
        /// Its offset in the file.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// A message refers to a connection id that has no connection record.
    #[error(
        "{path}: message in chunk at offset {chunk_offset} refers to unknown connection {conn}"
    )]
    UnknownConnection {
        /// The file.
        path: PathBuf,
        /// Offset of the chunk holding the message.
        chunk_offset: u64,
        /// The connection id.
        conn: u32,
    },
    /// A typed decode was asked for a message of another type.
    #[error("{path}: topic {topic}: expected {expected}, connection has {found}")]
    TypeMismatch {
        /// The file.
        path: PathBuf,
        /// Topic of the message.
        topic: String,
        /// Requested type and md5sum, `pkg/Type (md5 …)`.
        expected: String,
        /// Connection's type and md5sum, `pkg/Type (md5 …)`.
        found: String,
    },
    /// A message's bytes do not decode as its type.
    #[error("{path}: topic {topic}, message at t={time}: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Record time.
        time: RosTime,
        /// The decoding error.
        source: Box<RosDecodeError>,
    },
    /// A connection passed to the writer is invalid.
    #[error("{path}: invalid connection for topic {topic:?}: {reason}")]
    InvalidConnection {
        /// The bag being written.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// What is wrong.
        reason: String,
    },
    /// A message was written to a connection id this writer did not hand out.
    #[error("{path}: no connection with id {id} in this writer")]
    NoSuchConnection {
        /// The bag being written.
        path: PathBuf,
        /// The id.
        id: u32,
    },
    /// A message is too large for a bag record (4 GiB).
    #[error("{path}: message of {len} bytes on topic {topic} does not fit in a bag record")]
    MessageTooLarge {
        /// The bag being written.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Serialized size.
        len: usize,
    },
    /// A typed write used a connection of another type.
    #[error("{path}: topic {topic} carries {connection_type}, not {message_type}")]
    WrongMessageType {
        /// The bag being written.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Connection's type.
        connection_type: String,
        /// Type written.
        message_type: &'static str,
    },
    /// A pose topic has a type the pose reader does not understand.
    #[error(
        "{path}: topic {topic} has type {msg_type}; pose samples come from geometry_msgs/PoseStamped or nav_msgs/Odometry"
    )]
    NotAPoseTopic {
        /// The file.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Its type.
        msg_type: String,
    },
    /// A requested topic is not in the bag.
    #[error("{path}: topic {topic} is not in the bag (topics: {available})")]
    NoSuchTopic {
        /// The file.
        path: PathBuf,
        /// Requested topic.
        topic: String,
        /// Topics present, comma-separated.
        available: String,
    },
}

/// Append a header field `name=value` (with its u32 length) to `out`.
pub(crate) fn put_field(out: &mut Vec<u8>, name: &str, value: &[u8]) {
    out.extend_from_slice(&((name.len() + 1 + value.len()) as u32).to_le_bytes());
    out.extend_from_slice(name.as_bytes());
    out.push(b'=');
    out.extend_from_slice(value);
}

/// Encode a time header value (sec, nsec as u32 LE).
pub(crate) fn time_bytes(t: RosTime) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[..4].copy_from_slice(&t.sec.to_le_bytes());
    b[4..].copy_from_slice(&t.nsec.to_le_bytes());
    b
}

/// Append a whole record (`header_len, header, data_len, data`) to `out`.
pub(crate) fn put_record(out: &mut Vec<u8>, header: &[u8], data: &[u8]) {
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(header);
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
}

/// Parse header fields `(name, value)`; `Err(reason)` if malformed.
pub(crate) fn parse_fields(mut header: &[u8]) -> Result<Vec<(&str, &[u8])>, String> {
    let mut fields = Vec::new();
    while !header.is_empty() {
        if header.len() < 4 {
            return Err(format!(
                "{} stray bytes at the end of a header",
                header.len()
            ));
        }
        let len = u32::from_le_bytes([header[0], header[1], header[2], header[3]]) as usize;
        let rest = &header[4..];
        if len > rest.len() {
            return Err(format!(
                "header field of {len} bytes but only {} left in the header",
                rest.len()
            ));
        }
        let field = &rest[..len];
        let eq = field
            .iter()
            .position(|&b| b == b'=')
            .ok_or_else(|| "header field without '='".to_string())?;
        let name = std::str::from_utf8(&field[..eq])
            .map_err(|_| "header field name is not UTF-8".to_string())?;
        fields.push((name, &field[eq + 1..]));
        header = &rest[len..];
    }
    Ok(fields)
}
