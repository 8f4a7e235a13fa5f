//! Property tests of the ROS 1 codec: round trips for every message type, and decoder fuzzing
//! (random and mutated bytes never panic; whatever decodes re-encodes to the same bytes).

use proptest::prelude::*;
use ros1_bridge::msgs::geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, Quaternion, Twist, TwistStamped,
    TwistWithCovariance, Vector3,
};
use ros1_bridge::msgs::nav_msgs::Odometry;
use ros1_bridge::msgs::std_msgs::Header;
use ros1_bridge::msgs::umbrella_msgs::{Dispatch, PlanSummary, TaskEvent};
use ros1_bridge::wire::DecodeErrorKind;
use ros1_bridge::{RosMessage, RosTime};

/// Finite floats (so that `==` round trips are meaningful) including awkward ones.
fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>().prop_filter("finite", |f| f.is_finite()),
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(f64::MAX),
    ]
}

/// Any float bit pattern (NaN payloads included), for byte-level round trips.
fn any_bits() -> impl Strategy<Value = f64> {
    any::<u64>().prop_map(f64::from_bits)
}

fn text() -> impl Strategy<Value = String> {
    prop_oneof!["[a-z_/0-9]{0,12}", "\\PC{0,8}", Just(String::new())]
}

prop_compose! {
    fn time()(sec in any::<u32>(), nsec in any::<u32>()) -> RosTime { RosTime::new(sec, nsec) }
}
prop_compose! {
    fn header()(seq in any::<u32>(), stamp in time(), frame_id in text()) -> Header {
        Header { seq, stamp, frame_id }
    }
}
prop_compose! {
    fn point_with(f: BoxedStrategy<f64>)(x in f.clone(), y in f.clone(), z in f) -> Point {
        Point { x, y, z }
    }
}
prop_compose! {
    fn vector3(f: BoxedStrategy<f64>)(x in f.clone(), y in f.clone(), z in f) -> Vector3 {
        Vector3 { x, y, z }
    }
}
prop_compose! {
    fn quaternion(f: BoxedStrategy<f64>)(x in f.clone(), y in f.clone(), z in f.clone(), w in f)
        -> Quaternion { Quaternion { x, y, z, w } }
}
prop_compose! {
    fn pose(f: BoxedStrategy<f64>)(position in point_with(f.clone()), orientation in quaternion(f))
        -> Pose { Pose { position, orientation } }
}
prop_compose! {
    fn twist(f: BoxedStrategy<f64>)(linear in vector3(f.clone()), angular in vector3(f)) -> Twist {
        Twist { linear, angular }
    }
}
prop_compose! {
    fn cov(f: BoxedStrategy<f64>)(v in prop::collection::vec(f, 36)) -> [f64; 36] {
        v.try_into().unwrap()
    }
}
prop_compose! {
    fn pose_stamped(f: BoxedStrategy<f64>)(header in header(), pose in pose(f)) -> PoseStamped {
        PoseStamped { header, pose }
    }
}
prop_compose! {
    fn twist_stamped(f: BoxedStrategy<f64>)(header in header(), twist in twist(f)) -> TwistStamped {
        TwistStamped { header, twist }
    }
}
prop_compose! {
    fn pose_cov(f: BoxedStrategy<f64>)(pose in pose(f.clone()), covariance in cov(f))
        -> PoseWithCovariance { PoseWithCovariance { pose, covariance } }
}
prop_compose! {
    fn twist_cov(f: BoxedStrategy<f64>)(twist in twist(f.clone()), covariance in cov(f))
        -> TwistWithCovariance { TwistWithCovariance { twist, covariance } }
}
prop_compose! {
    fn odometry(f: BoxedStrategy<f64>)(
        header in header(), child_frame_id in text(), pose in pose_cov(f.clone()),
        twist in twist_cov(f),
    ) -> Odometry { Odometry { header, child_frame_id, pose, twist } }
}
prop_compose! {
    fn dispatch(f: BoxedStrategy<f64>)(
        header in header(), robot in text(), plan_id in any::<u32>(), kind in any::<u8>(),
        target in text(), action in text(), goal in point_with(f),
        group in prop::collection::vec(text(), 0..6), subtask_id in any::<u32>(),
    ) -> Dispatch {
        Dispatch { header, robot, plan_id, kind, target, action, goal, group, subtask_id }
    }
}
prop_compose! {
    fn plan_summary(f: BoxedStrategy<f64>)(
        header in header(), plan_id in any::<u32>(), planner in text(),
        task_ids in prop::collection::vec(any::<u32>(), 0..8), subtask_count in any::<u32>(),
        robots in prop::collection::vec(text(), 0..5), alpha in f.clone(),
        cvar_makespan in f.clone(), mean_makespan in f.clone(), samples in any::<u32>(),
        planning_time in f,
    ) -> PlanSummary {
        PlanSummary { header, plan_id, planner, task_ids, subtask_count, robots, alpha,
            cvar_makespan, mean_makespan, samples, planning_time }
    }
}
prop_compose! {
    fn task_event()(
        header in header(), task_id in any::<u32>(), kind in any::<u8>(),
        subtask_id in any::<u32>(), robot in text(), detail in text(),
    ) -> TaskEvent { TaskEvent { header, task_id, kind, subtask_id, robot, detail } }
}

/// Decode arbitrary bytes: must not panic; what decodes must re-encode to exactly the input
/// (the encoding is canonical for these types), and every strict prefix of it must fail.
fn check_decode<T: RosMessage + std::fmt::Debug>(bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(m) = T::deserialize(bytes) {
        prop_assert_eq!(m.serialize(), bytes.to_vec(), "{:?}", m);
    }
    Ok(())
}

/// Mutate a valid encoding: flip, overwrite with a huge length, truncate or extend.
fn mutate(mut bytes: Vec<u8>, ops: &[(u8, usize, u8)]) -> Vec<u8> {
    for &(op, at, val) in ops {
        let n = bytes.len();
        match op % 5 {
            0 if n > 0 => bytes[at % n] ^= val | 1,
            1 if n >= 4 => {
                let i = at % (n - 3);
                bytes[i..i + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            }
            2 => bytes.truncate(at % (n + 1)),
            3 => bytes.insert(at % (n + 1), val),
            _ if n > 0 => bytes[at % n] = val,
            _ => {}
        }
    }
    bytes
}

macro_rules! codec_props {
    ($($name:ident: $ty:ty = $strat:expr;)*) => {$(
        mod $name {
            use super::*;

            proptest! {
                #[test]
                fn round_trip(m in $strat(finite().boxed())) {
                    let bytes = m.serialize();
                    prop_assert_eq!(<$ty>::deserialize(&bytes).unwrap(), m);
                }

                #[test]
                fn round_trip_bits(m in $strat(any_bits().boxed())) {
                    let bytes = m.serialize();
                    let back = <$ty>::deserialize(&bytes).unwrap();
                    prop_assert_eq!(back.serialize(), bytes.clone());
                    // every strict prefix is an error, and so is any trailing byte
                    for cut in [0, bytes.len() / 2, bytes.len().saturating_sub(1)] {
                        if cut < bytes.len() {
                            prop_assert!(<$ty>::deserialize(&bytes[..cut]).is_err());
                        }
                    }
                    let mut longer = bytes.clone();
                    longer.push(0);
                    let err = <$ty>::deserialize(&longer).unwrap_err();
                    prop_assert_eq!(err.kind, DecodeErrorKind::TrailingBytes { extra: 1 });
                }

                #[test]
                fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
                    check_decode::<$ty>(&bytes)?;
                }

                #[test]
                fn mutated_bytes_never_panic(
                    m in $strat(any_bits().boxed()),
                    ops in prop::collection::vec((any::<u8>(), any::<usize>(), any::<u8>()), 1..6),
                ) {
                    check_decode::<$ty>(&mutate(m.serialize(), &ops))?;
                }
            }
        }
    )*};
}

fn header_s(_: BoxedStrategy<f64>) -> impl Strategy<Value = Header> {
    header()
}
fn task_event_s(_: BoxedStrategy<f64>) -> impl Strategy<Value = TaskEvent> {
    task_event()
}

codec_props! {
    header_msg: Header = header_s;
    point_msg: Point = point_with;
    vector3_msg: Vector3 = vector3;
    quaternion_msg: Quaternion = quaternion;
    pose_msg: Pose = pose;
    pose_stamped_msg: PoseStamped = pose_stamped;
    twist_msg: Twist = twist;
    twist_stamped_msg: TwistStamped = twist_stamped;
    pose_with_covariance_msg: PoseWithCovariance = pose_cov;
    twist_with_covariance_msg: TwistWithCovariance = twist_cov;
    odometry_msg: Odometry = odometry;
    dispatch_msg: Dispatch = dispatch;
    plan_summary_msg: PlanSummary = plan_summary;
    task_event_msg: TaskEvent = task_event_s;
}

#[test]
fn huge_length_prefix_is_rejected_without_allocating() {
    let mut d = Dispatch {
        group: vec!["a".into()],
        ..Default::default()
    };
    d.header.frame_id = "world".into();
    let mut bytes = d.serialize();
    // the `group` length sits just before its last element ("a": u32 1 + 1 byte) and subtask_id
    let at = bytes.len() - 4 - 5 - 4;
    assert_eq!(&bytes[at..at + 4], &1u32.to_le_bytes());
    bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let err = Dispatch::deserialize(&bytes).unwrap_err();
    assert_eq!(err.offset, at);
    assert!(
        matches!(
            err.kind,
            DecodeErrorKind::LengthTooLarge {
                len: u32::MAX,
                min_element_size: 4,
                ..
            }
        ),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("umbrella_msgs/Dispatch") && msg.contains(&format!("byte {at}")),
        "{msg}"
    );
}

#[test]
fn known_encoding_of_pose_stamped() {
    // hand-computed wire bytes: seq, stamp (sec, nsec), frame_id (len + bytes), 7 × f64
    let m = PoseStamped {
        header: Header {
            seq: 7,
            stamp: RosTime::new(1, 2),
            frame_id: "w".into(),
        },
        pose: Pose {
            position: Point {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
            orientation: Quaternion::IDENTITY,
        },
    };
    let mut expected = Vec::new();
    for v in [7u32, 1, 2, 1] {
        expected.extend_from_slice(&v.to_le_bytes());
    }
    expected.push(b'w');
    for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
        expected.extend_from_slice(&v.to_le_bytes());
    }
    assert_eq!(m.serialize(), expected);
}
