//! md5sums and full definitions against the reference implementations: Debian's genpy/genmsg
//! (installed message classes and our catkin package) and PyPI rosbags.

mod common;

use std::collections::BTreeMap;

use common::{msg_dir, oracle, require, ros_python, rosbags_python};
use ros1_bridge::msgs::actionlib_msgs::{GoalID, GoalStatus, GoalStatusArray};
use ros1_bridge::msgs::geometry_msgs::{
    Point, Pose, PoseStamped, PoseWithCovariance, Quaternion, Twist, TwistStamped,
    TwistWithCovariance, Vector3,
};
use ros1_bridge::msgs::move_base_msgs::{
    MoveBaseActionFeedback, MoveBaseActionGoal, MoveBaseActionResult, MoveBaseGoal, MoveBaseResult,
};
use ros1_bridge::msgs::nav_msgs::Odometry;
use ros1_bridge::msgs::std_msgs::Header;
use ros1_bridge::msgs::umbrella_msgs::{
    self as um, Dispatch, DispatchKind, PlanSummary, TaskEvent,
};
use ros1_bridge::{RosMessage, embedded_registry};

/// `(TYPE, MD5, DEFINITION)` of every standard type we ship.
fn standard_types() -> Vec<(&'static str, &'static str, &'static str)> {
    macro_rules! t {
        ($($ty:ty),*) => { vec![$((<$ty>::TYPE, <$ty>::MD5, <$ty>::DEFINITION)),*] };
    }
    t!(
        Header,
        Point,
        Vector3,
        Quaternion,
        Pose,
        PoseStamped,
        Twist,
        TwistStamped,
        PoseWithCovariance,
        TwistWithCovariance,
        Odometry,
        GoalID,
        GoalStatus,
        GoalStatusArray,
        MoveBaseGoal,
        MoveBaseActionGoal,
        MoveBaseResult,
        MoveBaseActionResult,
        MoveBaseActionFeedback
    )
}

#[test]
fn well_known_md5s_without_peers() {
    // the md5sums every ROS 1 user sees in `rosmsg md5` / `rosbag info`
    assert_eq!(Header::MD5, "2176decaecbce78abc3b96ef049fabed");
    assert_eq!(Point::MD5, "4a842b65f413084dc2b10fb484ea7f17");
    assert_eq!(Quaternion::MD5, "a779879fadf0160734f906b8c19c7004");
    assert_eq!(Pose::MD5, "e45d45a5a1ce597b249e23fb30fc871f");
    assert_eq!(PoseStamped::MD5, "d3812c3cbc69362b77dc0b19b345f8f5");
    assert_eq!(Twist::MD5, "9f195f881246fdfa2798d1d3eebca84a");
    assert_eq!(Odometry::MD5, "cd5e73d190d741a2f92e81eda573aca7");
    // printed by Debian's python3-move-base-msgs 1.14.1 and python3-actionlib-msgs 1.13.1
    assert_eq!(GoalStatus::MD5, "d388f9b87b3c471f784434d671988d4a");
    assert_eq!(MoveBaseActionGoal::MD5, "660d6895a1b9a16dce51fbdd9a64a56b");
    assert_eq!(
        MoveBaseActionResult::MD5,
        "1eb06eeff08fa7ea874431638cb52332"
    );
    assert_eq!(MoveBaseResult::MD5, "d41d8cd98f00b204e9800998ecf8427e");
    // and the registry agrees with the build-time constants
    let reg = embedded_registry();
    for (ty, md5, def) in standard_types() {
        assert_eq!(reg.md5(ty).unwrap(), md5, "{ty}");
        assert_eq!(reg.full_definition(ty).unwrap(), def, "{ty}");
    }
    assert_eq!(reg.md5(Dispatch::TYPE).unwrap(), Dispatch::MD5);
    assert_eq!(
        reg.srv_md5("umbrella_msgs/SubmitTask").unwrap(),
        um::SUBMIT_TASK_SRV_MD5
    );
}

#[test]
fn md5_and_full_text_match_genpy_for_installed_types() {
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with genpy)",
    ) else {
        return;
    };
    let types = standard_types();
    let names: Vec<&str> = types.iter().map(|t| t.0).collect();
    let got = oracle(
        &py,
        "ros_oracle.py",
        &[&["types"], names.as_slice()].concat(),
    );
    for (ty, md5, def) in types {
        assert_eq!(got[ty]["md5"], md5, "md5 of {ty}");
        assert_eq!(got[ty]["full_text"], def, "full definition of {ty}");
    }
}

#[test]
fn umbrella_md5s_match_rosbags() {
    let Some(py) = require(rosbags_python(), "PyPI rosbags") else {
        return;
    };
    let dir = msg_dir().join("umbrella_msgs/msg");
    let files: Vec<(String, &str, &str)> = [
        ("Dispatch.msg", Dispatch::TYPE, Dispatch::MD5),
        ("PlanSummary.msg", PlanSummary::TYPE, PlanSummary::MD5),
        ("TaskEvent.msg", TaskEvent::TYPE, TaskEvent::MD5),
    ]
    .into_iter()
    .map(|(f, t, m)| (dir.join(f).display().to_string(), t, m))
    .collect();
    let mut args = vec!["md5"];
    for (f, t, _) in &files {
        args.push(f);
        args.push(t);
    }
    let got = oracle(&py, "rosbags_oracle.py", &args);
    for (_, ty, md5) in &files {
        assert_eq!(got[ty], *md5, "rosbags md5 of {ty}");
    }
}

#[test]
fn umbrella_package_matches_genmsg() {
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with genmsg)",
    ) else {
        return;
    };
    let pkg = msg_dir().join("umbrella_msgs");
    let got = oracle(&py, "ros_oracle.py", &["genmsg", pkg.to_str().unwrap()]);
    let expected: BTreeMap<&str, (&str, Option<&str>)> = [
        (Dispatch::TYPE, (Dispatch::MD5, Some(Dispatch::DEFINITION))),
        (
            PlanSummary::TYPE,
            (PlanSummary::MD5, Some(PlanSummary::DEFINITION)),
        ),
        (
            TaskEvent::TYPE,
            (TaskEvent::MD5, Some(TaskEvent::DEFINITION)),
        ),
        ("umbrella_msgs/SubmitTask", (um::SUBMIT_TASK_SRV_MD5, None)),
        ("umbrella_msgs/CancelTask", (um::CANCEL_TASK_SRV_MD5, None)),
        ("umbrella_msgs/ListTasks", (um::LIST_TASKS_SRV_MD5, None)),
    ]
    .into_iter()
    .collect();
    assert_eq!(
        got.as_object().unwrap().len(),
        expected.len(),
        "genmsg saw other files: {got}"
    );
    for (ty, (md5, def)) in expected {
        assert_eq!(got[ty]["md5"], md5, "genmsg md5 of {ty}");
        if let Some(def) = def {
            assert_eq!(got[ty]["full_text"], def, "genmsg full text of {ty}");
        }
    }
}

#[test]
fn rospy_modules_generated_from_our_catkin_package_have_our_md5s() {
    // what `catkin_make` produces for rospy users of ros1_bridge/msg/umbrella_msgs
    let Some(py) = require(ros_python(), "Debian ROS 1 Python (genpy generators)") else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let pkg = msg_dir().join("umbrella_msgs");
    let got = oracle(
        &py,
        "ros_oracle.py",
        &["genpy", pkg.to_str().unwrap(), out.path().to_str().unwrap()],
    );
    assert_eq!(got[Dispatch::TYPE], Dispatch::MD5);
    assert_eq!(got[PlanSummary::TYPE], PlanSummary::MD5);
    assert_eq!(got[TaskEvent::TYPE], TaskEvent::MD5);
    assert_eq!(got["umbrella_msgs/SubmitTask"], um::SUBMIT_TASK_SRV_MD5);
    assert_eq!(got["umbrella_msgs/CancelTask"], um::CANCEL_TASK_SRV_MD5);
    assert_eq!(got["umbrella_msgs/ListTasks"], um::LIST_TASKS_SRV_MD5);
}

#[test]
fn genpy_class_generated_from_our_definition_has_our_md5() {
    // what a rospy subscriber does with the definition we send or store in a bag
    let Some(py) = require(
        ros_python(),
        "Debian ROS 1 Python (/usr/bin/python3 with genpy)",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    for (ty, md5, def) in [
        (Dispatch::TYPE, Dispatch::MD5, Dispatch::DEFINITION),
        (Odometry::TYPE, Odometry::MD5, Odometry::DEFINITION),
    ] {
        let f = dir.path().join("def.txt");
        std::fs::write(&f, def).unwrap();
        let got = oracle(&py, "ros_oracle.py", &["dynamic", ty, f.to_str().unwrap()]);
        assert_eq!(got["md5"], md5, "genpy.dynamic md5 of {ty}");
    }
}

#[test]
fn dispatch_constants_match_the_msg_file() {
    let reg = embedded_registry();
    let spec = reg.get(Dispatch::TYPE).unwrap();
    let consts: Vec<(&str, u8)> = spec
        .constants
        .iter()
        .map(|c| (c.name.as_str(), c.value_text.parse().unwrap()))
        .collect();
    assert_eq!(
        consts,
        vec![
            ("GO_TO", Dispatch::GO_TO),
            ("PERFORM", Dispatch::PERFORM),
            ("WAIT_FOR_GROUP", Dispatch::WAIT_FOR_GROUP),
            ("HOLD", Dispatch::HOLD),
            ("IDLE", Dispatch::IDLE),
        ]
    );
    for (_, v) in consts {
        assert_eq!(DispatchKind::try_from(v).unwrap() as u8, v);
    }
    let spec = reg.get(TaskEvent::TYPE).unwrap();
    let names: Vec<(&str, &str)> = spec
        .constants
        .iter()
        .map(|c| (c.name.as_str(), c.value_text.as_str()))
        .collect();
    assert_eq!(names[0], ("SUBMITTED", "0"));
    assert_eq!(names[6], ("REPLANNED", "6"));
    assert_eq!(TaskEvent::REPLANNED, 6);
    // field order of the Rust structs equals the .msg field order
    let fields: Vec<&str> = reg
        .get(Dispatch::TYPE)
        .unwrap()
        .fields
        .iter()
        .map(|f| f.name.as_str())
        .collect();
    assert_eq!(
        fields,
        [
            "header",
            "robot",
            "plan_id",
            "kind",
            "target",
            "action",
            "goal",
            "group",
            "subtask_id"
        ]
    );
}
