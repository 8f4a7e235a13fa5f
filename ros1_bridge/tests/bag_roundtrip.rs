//! Our writer read back by our reader (no peers needed): chunking, index records, ordering,
//! validation errors, typed decoding and pose extraction.

mod common;

use std::io::Cursor;

use common::*;
use ros1_bridge::bag::{BAG_HEADER_LENGTH, BAG_MAGIC};
use ros1_bridge::msgs::geometry_msgs::{Point, Pose, PoseStamped};
use ros1_bridge::msgs::nav_msgs::Odometry;
use ros1_bridge::msgs::std_msgs::Header;
use ros1_bridge::msgs::umbrella_msgs::Dispatch;
use ros1_bridge::{
    BagError, BagReader, BagWriter, PoseTimeSource, RosMessage, RosTime, read_pose_samples,
    read_pose_samples_with,
};

#[test]
fn writer_reader_round_trip_many_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.bag");
    let written = write_sample_bag(&path, 400, 1024);
    let reader = BagReader::open(&path).unwrap();
    assert_eq!(reader.message_count(), 400);
    let (conn_count, chunk_count) = reader.header_counts();
    assert_eq!(conn_count, 4);
    assert_eq!(chunk_count as usize, reader.chunks().len());
    assert!(chunk_count > 20, "{chunk_count} chunks");
    let topics = reader.topics();
    assert_eq!(topics, vec![UGV, DISPATCH, UAV1, UAV2]);
    let disp = reader.connections().find(|c| c.topic == DISPATCH).unwrap();
    assert_eq!(
        (disp.msg_type.as_str(), disp.md5sum.as_str(), disp.latching),
        (Dispatch::TYPE, Dispatch::MD5, true)
    );
    assert_eq!(disp.message_definition, Dispatch::DEFINITION);
    assert_same_messages(&our_entries(&path), &written, "round trip");
    // chunk infos bound their messages' times and count them
    let (start, end) = reader.time_range().unwrap();
    assert_eq!(start, RosTime::new(1_650_000_000, 123));
    assert_eq!(end, RosTime::new(1_650_000_039, 900_000_123));
    let mut in_order = reader
        .messages()
        .map(|m| m.unwrap().time)
        .collect::<Vec<_>>();
    let sorted = {
        let mut s = in_order.clone();
        s.sort();
        s
    };
    assert_eq!(in_order, sorted, "file order is write order here");
    in_order.dedup();
    assert_eq!(in_order.len(), 400);
}

#[test]
fn bag_header_is_padded_to_4096_and_rewritten() {
    let mut w = BagWriter::new(Cursor::new(Vec::new())).unwrap();
    let c = w.add_connection_for::<Point>("/p", false).unwrap();
    w.write_message(c, RosTime::new(5, 0), &Point::default())
        .unwrap();
    let bytes = w.finish().unwrap().into_inner();
    assert!(bytes.starts_with(BAG_MAGIC));
    let at = BAG_MAGIC.len();
    let header_len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    let data_len = u32::from_le_bytes(
        bytes[at + 4 + header_len..at + 8 + header_len]
            .try_into()
            .unwrap(),
    ) as usize;
    assert_eq!(header_len + data_len, BAG_HEADER_LENGTH);
    // index_pos is filled in: the file is readable
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.bag");
    std::fs::write(&path, &bytes).unwrap();
    let r = BagReader::open(&path).unwrap();
    assert_eq!(r.header_counts(), (1, 1));
    assert_eq!(r.message_count(), 1);
}

#[test]
fn file_and_memory_writers_are_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.bag");
    write_sample_bag(&path, 50, 700);
    let mut w = BagWriter::new(Cursor::new(Vec::new()))
        .unwrap()
        .with_chunk_threshold(700);
    // same connections and messages, via the raw API, copied from the file
    let reader = BagReader::open(&path).unwrap();
    for c in reader.connections() {
        w.add_connection(
            &c.topic,
            &c.msg_type,
            &c.md5sum,
            &c.message_definition,
            c.latching,
        )
        .unwrap();
    }
    for m in reader.messages() {
        let m = m.unwrap();
        w.write(ros1_bridge::ConnectionId(m.connection.id), m.time, &m.data)
            .unwrap();
    }
    let bytes = w.finish().unwrap().into_inner();
    assert_eq!(bytes, std::fs::read(&path).unwrap());
}

#[test]
fn out_of_order_times_empty_connections_and_big_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("o.bag");
    let mut w = BagWriter::create(&path).unwrap().with_chunk_threshold(4096);
    let quiet = w.add_connection_for::<Odometry>("/quiet", false).unwrap();
    let c = w.add_connection_for::<PoseStamped>("/p", false).unwrap();
    let raw = w
        .add_connection(
            "/blob",
            "std_msgs/String",
            "992ce8a1687cec8c8bd883ec73ca41d1",
            "string data\n",
            false,
        )
        .unwrap();
    let times = [30u32, 10, 20, 5, 25];
    for (i, &s) in times.iter().enumerate() {
        let m = PoseStamped {
            header: Header {
                seq: i as u32,
                ..Default::default()
            },
            ..Default::default()
        };
        w.write_message(c, RosTime::new(s, 0), &m).unwrap();
    }
    // a message larger than the chunk threshold gets a chunk of its own
    let big = "x".repeat(100_000);
    let mut data = (big.len() as u32).to_le_bytes().to_vec();
    data.extend_from_slice(big.as_bytes());
    w.write(raw, RosTime::new(7, 0), &data).unwrap();
    assert_eq!(w.message_count(), 6);
    w.finish().unwrap();
    let _ = quiet;

    let r = BagReader::open(&path).unwrap();
    assert_eq!(r.connections().count(), 3);
    assert_eq!(r.message_count(), 6);
    assert_eq!(
        r.chunks().len(),
        1,
        "all fit one flush; the big one closes it"
    );
    let chunk = &r.chunks()[0];
    assert_eq!(chunk.start_time, RosTime::new(5, 0));
    assert_eq!(chunk.end_time, RosTime::new(30, 0));
    let file_order: Vec<u32> = r.messages().map(|m| m.unwrap().time.sec).collect();
    assert_eq!(file_order, [30, 10, 20, 5, 25, 7]);
    let sorted: Vec<u32> = r
        .read_all_sorted()
        .unwrap()
        .iter()
        .map(|m| m.time.sec)
        .collect();
    assert_eq!(sorted, [5, 7, 10, 20, 25, 30]);
    let blob = r
        .messages()
        .find(|m| m.as_ref().unwrap().topic() == "/blob");
    assert_eq!(blob.unwrap().unwrap().data, data);
}

#[test]
fn empty_bag_is_valid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.bag");
    BagWriter::create(&path).unwrap().finish().unwrap();
    let r = BagReader::open(&path).unwrap();
    assert_eq!(r.header_counts(), (0, 0));
    assert_eq!(r.messages().count(), 0);
    assert!(r.time_range().is_none());
}

#[test]
fn dropped_writer_still_finishes_the_bag() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.bag");
    {
        let mut w = BagWriter::create(&path).unwrap();
        let c = w.add_connection_for::<Point>("/p", false).unwrap();
        for i in 0..3 {
            w.write_message(c, RosTime::new(i, 0), &Point::default())
                .unwrap();
        }
    }
    assert_eq!(BagReader::open(&path).unwrap().message_count(), 3);
}

#[test]
fn writer_rejects_invalid_input_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.bag");
    let mut w = BagWriter::create(&path).unwrap();
    let bad_md5 = w
        .add_connection("/a", "pkg/T", "xyz", "", false)
        .unwrap_err();
    assert!(
        bad_md5
            .to_string()
            .contains("md5sum must be 32 lowercase hex"),
        "{bad_md5}"
    );
    assert!(bad_md5.to_string().contains("w.bag"), "{bad_md5}");
    let bad_type = w
        .add_connection("/a", "NoPackage", Point::MD5, "", false)
        .unwrap_err();
    assert!(bad_type.to_string().contains("pkg/Type"), "{bad_type}");
    let empty = w
        .add_connection("", Point::TYPE, Point::MD5, "", false)
        .unwrap_err();
    assert!(empty.to_string().contains("empty topic"), "{empty}");
    let c = w.add_connection_for::<Point>("/p", false).unwrap();
    let wrong = w
        .write_message(c, RosTime::default(), &PoseStamped::default())
        .unwrap_err();
    assert!(
        matches!(wrong, BagError::WrongMessageType { .. }),
        "{wrong}"
    );
    assert!(
        wrong.to_string().contains("/p carries geometry_msgs/Point"),
        "{wrong}"
    );
    let missing = w
        .write(ros1_bridge::ConnectionId(9), RosTime::default(), &[])
        .unwrap_err();
    assert!(
        missing.to_string().contains("no connection with id 9"),
        "{missing}"
    );
    w.finish().unwrap();
}

#[test]
fn typed_decode_checks_the_connection_type() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.bag");
    write_sample_bag(&path, 4, 1 << 20);
    let r = BagReader::open(&path).unwrap();
    let m = r.messages().next().unwrap().unwrap();
    assert_eq!(m.topic(), UAV1);
    let err = m.decode::<Odometry>().unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains(UAV1)
            && text.contains("expected nav_msgs/Odometry")
            && text.contains("geometry_msgs/PoseStamped"),
        "{text}"
    );
    assert_eq!(m.decode::<PoseStamped>().unwrap().header.seq, 0);
}

#[test]
fn pose_samples_from_pose_stamped_and_odometry() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.bag");
    write_sample_bag(&path, 40, 2048);
    let s = read_pose_samples(&path, &[UAV1, UGV]).unwrap();
    assert_eq!(s.len(), 20);
    assert!(s.windows(2).all(|w| w[0].time_s <= w[1].time_s));
    let first_odom = s.iter().find(|p| &*p.topic == UGV).unwrap();
    // message 2 of the sample bag: x = 0.2, y = -2/3, z = 1.5 + sin(2/9), stamp 1650000000.2
    assert!((first_odom.x - 0.2).abs() < 1e-12);
    assert!((first_odom.y + 2.0 / 3.0).abs() < 1e-12);
    assert!((first_odom.z - (1.5 + (2.0f64 / 9.0).sin())).abs() < 1e-12);
    assert!((first_odom.time_s - 1_650_000_000.2).abs() < 1e-6);
    // all pose topics when none are named
    let all = read_pose_samples(&path, &[]).unwrap();
    assert_eq!(all.len(), 30);
    let err = read_pose_samples(&path, &[DISPATCH]).unwrap_err();
    assert!(matches!(err, BagError::NotAPoseTopic { .. }), "{err}");
    let err = read_pose_samples(&path, &["/nope"]).unwrap_err();
    assert!(err.to_string().contains("/nope is not in the bag"), "{err}");
}

#[test]
fn pose_time_source_falls_back_to_record_time_for_unstamped_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("u.bag");
    let mut w = BagWriter::create(&path).unwrap();
    let c = w
        .add_connection_for::<PoseStamped>("/mocap", false)
        .unwrap();
    let m = |stamp| PoseStamped {
        header: Header {
            stamp,
            ..Default::default()
        },
        pose: Pose {
            position: Point {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
            ..Default::default()
        },
    };
    w.write_message(c, RosTime::new(100, 0), &m(RosTime::default()))
        .unwrap();
    w.write_message(c, RosTime::new(101, 0), &m(RosTime::new(50, 500_000_000)))
        .unwrap();
    w.finish().unwrap();
    let times = |src| {
        read_pose_samples_with(&path, &["/mocap"], src)
            .unwrap()
            .iter()
            .map(|s| s.time_s)
            .collect::<Vec<_>>()
    };
    assert_eq!(times(PoseTimeSource::HeaderOrRecord), [50.5, 100.0]);
    assert_eq!(times(PoseTimeSource::Header), [0.0, 50.5]);
    assert_eq!(times(PoseTimeSource::Record), [100.0, 101.0]);
}
