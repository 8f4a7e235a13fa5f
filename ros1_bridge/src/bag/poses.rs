//! Pose samples from bags: the positions recorded on mocap/odometry topics, for replay and for
//! importing predictor training data.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;

use super::{BagError, BagReader};
use crate::msgs::geometry_msgs::PoseStamped;
use crate::msgs::nav_msgs::Odometry;
use crate::msgs::std_msgs::Header;
use crate::wire::{RosMessage, RosTime};

/// One position sample: `(topic, time_s, x, y, z)`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSample {
    /// Topic it was recorded on.
    pub topic: Arc<str>,
    /// Time in seconds since the epoch (see [`PoseTimeSource`]).
    pub time_s: f64,
    /// x position, metres, in the message's frame.
    pub x: f64,
    /// y position.
    pub y: f64,
    /// z position.
    pub z: f64,
}

/// Which timestamp a [`PoseSample`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseTimeSource {
    /// The message's `header.stamp` (measurement time), or the record time when the publisher
    /// left the stamp at zero.
    #[default]
    HeaderOrRecord,
    /// Always `header.stamp`.
    Header,
    /// Always the bag record time (when the recorder received the message).
    Record,
}

impl PoseTimeSource {
    fn pick(self, header: &Header, record: RosTime) -> RosTime {
        match self {
            Self::Header => header.stamp,
            Self::Record => record,
            Self::HeaderOrRecord if header.stamp.is_zero() => record,
            Self::HeaderOrRecord => header.stamp,
        }
    }
}

/// Every position recorded on `topics` (all PoseStamped/Odometry topics when `topics` is
/// empty), sorted by time, with [`PoseTimeSource::HeaderOrRecord`] times.
pub fn read_pose_samples(
    path: impl AsRef<Path>,
    topics: &[&str],
) -> Result<Vec<PoseSample>, BagError> {
    read_pose_samples_with(path, topics, PoseTimeSource::default())
}

/// Like [`read_pose_samples`] with a chosen time source. A requested topic that is missing or
/// carries another type is an error.
pub fn read_pose_samples_with(
    path: impl AsRef<Path>,
    topics: &[&str],
    time_source: PoseTimeSource,
) -> Result<Vec<PoseSample>, BagError> {
    let reader = BagReader::open(path)?;
    let is_pose_type = |t: &str| t == PoseStamped::TYPE || t == Odometry::TYPE;
    let wanted: BTreeSet<&str> = if topics.is_empty() {
        reader
            .connections()
            .filter(|c| is_pose_type(&c.msg_type))
            .map(|c| c.topic.as_str())
            .collect()
    } else {
        for &topic in topics {
            let conns: Vec<_> = reader.connections().filter(|c| c.topic == topic).collect();
            if conns.is_empty() {
                return Err(BagError::NoSuchTopic {
                    path: reader.path().to_path_buf(),
                    topic: topic.to_string(),
                    available: reader.topics().join(", "),
                });
            }
            if let Some(c) = conns.iter().find(|c| !is_pose_type(&c.msg_type)) {
                return Err(BagError::NotAPoseTopic {
                    path: reader.path().to_path_buf(),
                    topic: topic.to_string(),
                    msg_type: c.msg_type.clone(),
                });
            }
        }
        topics.iter().copied().collect()
    };
    let names: Vec<Arc<str>> = wanted.iter().map(|&t| Arc::from(t)).collect();
    let mut samples = Vec::new();
    for msg in reader.messages() {
        let msg = msg?;
        let Some(topic) = names.iter().find(|t| ***t == *msg.topic()) else {
            continue;
        };
        let (header, p) = if msg.is::<PoseStamped>() {
            let m: PoseStamped = msg.decode()?;
            (m.header, m.pose.position)
        } else if msg.is::<Odometry>() {
            let m: Odometry = msg.decode()?;
            (m.header, m.pose.pose.position)
        } else {
            // same type name with another md5sum: let decode report the mismatch
            msg.decode::<PoseStamped>()?;
            continue;
        };
        samples.push(PoseSample {
            topic: topic.clone(),
            time_s: time_source.pick(&header, msg.time).as_secs_f64(),
            x: p.x,
            y: p.y,
            z: p.z,
        });
    }
    samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    Ok(samples)
}
