//! Broken bags: truncated, corrupted, unindexed, foreign files. Every case gives an error that
//! names the file (and the record offset where known); none panics.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use ros1_bridge::bag::BAG_MAGIC;
use ros1_bridge::{BagError, BagReader};

/// Open and read everything, decoding each message with its typed decoder.
fn read_everything(path: &Path) -> Result<usize, BagError> {
    let reader = BagReader::open(path)?;
    let mut n = 0;
    for m in reader.messages() {
        let m = m?;
        match m.msg_type() {
            "geometry_msgs/PoseStamped" => {
                m.decode::<ros1_bridge::msgs::geometry_msgs::PoseStamped>()?;
            }
            "nav_msgs/Odometry" => {
                m.decode::<ros1_bridge::msgs::nav_msgs::Odometry>()?;
            }
            "umbrella_msgs/Dispatch" => {
                m.decode::<ros1_bridge::msgs::umbrella_msgs::Dispatch>()?;
            }
            _ => {}
        }
        n += 1;
    }
    Ok(n)
}

fn sample(dir: &Path) -> (PathBuf, Vec<u8>) {
    let path = dir.join("good.bag");
    write_sample_bag(&path, 60, 1500);
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

fn write_variant(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Small xorshift PRNG: deterministic corruption without extra dependencies.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Vec<usize> {
    hay.windows(needle.len())
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .collect()
}

#[test]
fn every_truncation_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (_, good) = sample(dir.path());
    let mut cuts: Vec<usize> = (0..200).collect();
    cuts.extend((200..good.len()).step_by(97));
    cuts.extend(good.len() - 64..good.len());
    let path = dir.path().join("cut.bag");
    for cut in cuts {
        std::fs::write(&path, &good[..cut]).unwrap();
        let err = read_everything(&path).expect_err(&format!("cut at {cut} must fail"));
        let text = err.to_string();
        assert!(text.contains("cut.bag"), "cut {cut}: {text}");
        if cut >= 13 + 8 + 4096 {
            // past the bag header: the index_pos it states is beyond the end of the file, or
            // the index section itself is cut short
            assert!(
                matches!(err, BagError::Truncated { .. }),
                "cut {cut}: {text}"
            );
            assert!(text.contains("offset"), "cut {cut}: {text}");
        }
    }
}

#[test]
fn random_corruption_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let (_, good) = sample(dir.path());
    let path = dir.path().join("bad.bag");
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut errors = 0;
    for _ in 0..400 {
        let mut bytes = good.clone();
        for _ in 0..1 + rng.below(4) {
            let at = rng.below(bytes.len());
            match rng.below(3) {
                0 => bytes[at] ^= 1 << rng.below(8),
                1 => bytes[at] = rng.next() as u8,
                _ => {
                    let end = (at + 4).min(bytes.len());
                    bytes[at..end].fill(0xff);
                }
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        if let Err(e) = read_everything(&path) {
            assert!(e.to_string().contains("bad.bag"), "{e}");
            errors += 1;
        }
    }
    // most single-byte damage lands in padding or payload floats; structural damage must show
    assert!(errors > 20, "only {errors} of 400 corruptions detected");
}

#[test]
fn corrupted_chunk_header_names_the_chunk_offset() {
    let dir = tempfile::tempdir().unwrap();
    let (good_path, good) = sample(dir.path());
    let first_chunk = BagReader::open(&good_path).unwrap().chunks()[0].pos as usize;
    // size field of the first chunk: "size=" then u32
    let size_at = find(&good[first_chunk..first_chunk + 64], b"size=")[0] + first_chunk + 5;
    let mut bytes = good.clone();
    bytes[size_at] ^= 0x40;
    let p = write_variant(dir.path(), "size.bag", &bytes);
    let err = read_everything(&p).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, BagError::Corrupt { offset, .. } if offset == first_chunk as u64),
        "{text}"
    );
    assert!(text.contains("declares size"), "{text}");

    let mut bytes = good.clone();
    let comp_at = find(&good[first_chunk..first_chunk + 64], b"none")[0] + first_chunk;
    bytes[comp_at..comp_at + 4].copy_from_slice(b"zstd");
    let p = write_variant(dir.path(), "comp.bag", &bytes);
    let text = read_everything(&p).unwrap_err().to_string();
    assert!(text.contains("unsupported compression \"zstd\""), "{text}");
}

#[test]
fn message_with_unknown_connection_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (_, good) = sample(dir.path());
    // message data records: header field "op=\x02" followed by "conn=" + u32
    let mut bytes = good.clone();
    let at = find(&good, b"op=\x02\x09\x00\x00\x00conn=")[0] + 4 + 4 + 5;
    bytes[at..at + 4].copy_from_slice(&77u32.to_le_bytes());
    let p = write_variant(dir.path(), "conn.bag", &bytes);
    let err = read_everything(&p).unwrap_err();
    assert!(
        matches!(err, BagError::UnknownConnection { conn: 77, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("unknown connection 77"));
}

#[test]
fn garbage_inside_a_message_payload_is_a_decode_error() {
    let dir = tempfile::tempdir().unwrap();
    let (good_path, good) = sample(dir.path());
    // the first Dispatch message's frame_id length: make it absurd
    let reader = BagReader::open(&good_path).unwrap();
    let first = reader
        .messages()
        .map(Result::unwrap)
        .find(|m| m.topic() == DISPATCH)
        .unwrap();
    let at = find(&good, &first.data)[0] + 12; // after seq and stamp
    let mut bytes = good.clone();
    bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = write_variant(dir.path(), "payload.bag", &bytes);
    let err = read_everything(&p).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, BagError::Decode { .. }), "{text}");
    assert!(
        text.contains(DISPATCH)
            && text.contains("umbrella_msgs/Dispatch")
            && text.contains("byte 12"),
        "{text}"
    );
}

#[test]
fn unindexed_and_inconsistent_headers() {
    let dir = tempfile::tempdir().unwrap();
    let (_, good) = sample(dir.path());
    let at = find(&good[..200], b"index_pos=")[0] + 10;
    let mut bytes = good.clone();
    bytes[at..at + 8].fill(0);
    let p = write_variant(dir.path(), "unindexed.bag", &bytes);
    let err = BagReader::open(&p).unwrap_err();
    assert!(matches!(err, BagError::Unindexed { .. }));
    assert!(err.to_string().contains("rosbag reindex"), "{err}");

    let mut bytes = good.clone();
    bytes[at..at + 8].copy_from_slice(&100u64.to_le_bytes());
    let p = write_variant(dir.path(), "inside.bag", &bytes);
    let text = BagReader::open(&p).unwrap_err().to_string();
    assert!(text.contains("points inside the bag header"), "{text}");

    let mut bytes = good.clone();
    let op = find(&good[..200], b"op=\x03")[0] + 3;
    bytes[op] = 0x05;
    let p = write_variant(dir.path(), "op.bag", &bytes);
    let text = BagReader::open(&p).unwrap_err().to_string();
    assert!(
        text.contains("corrupt bag header record at offset 13"),
        "{text}"
    );
}

#[test]
fn foreign_files_are_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let p = write_variant(dir.path(), "empty.bag", b"");
    assert!(matches!(
        BagReader::open(&p).unwrap_err(),
        BagError::Truncated { .. }
    ));
    let p = write_variant(dir.path(), "text.bag", b"hello world, not a bag at all");
    let err = BagReader::open(&p).unwrap_err();
    assert!(matches!(err, BagError::NotABag { .. }), "{err}");
    let p = write_variant(dir.path(), "old.bag", b"#ROSBAG V1.2\nsomething");
    let err = BagReader::open(&p).unwrap_err();
    assert!(
        err.to_string()
            .contains("unsupported bag format \"#ROSBAG V1.2\""),
        "{err}"
    );
    let p = write_variant(dir.path(), "magic_only.bag", BAG_MAGIC);
    let err = BagReader::open(&p).unwrap_err();
    assert!(
        err.to_string()
            .contains("truncated: bag header record at offset 13"),
        "{err}"
    );
    let err = BagReader::open(dir.path().join("missing.bag")).unwrap_err();
    assert!(
        err.to_string()
            .contains("missing.bag: I/O error while opening the bag"),
        "{err}"
    );
}
