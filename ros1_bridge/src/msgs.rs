//! Rust types for the ROS 1 messages the bridge speaks, with their wire codec. Their md5sums and
//! full definitions are computed at build time from the `.msg` text under `ros1_bridge/msg/`.

use crate::generated as g;
use crate::wire::{RosDecodeError, RosMessage, RosTime, RosWire, WireReader};

/// Define a struct whose ROS encoding is its fields in order.
macro_rules! ros_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl RosWire for $name {
            const MIN_WIRE_SIZE: usize = 0 $( + <$ty as RosWire>::MIN_WIRE_SIZE )*;
            fn encode(&self, out: &mut Vec<u8>) {
                $( self.$field.encode(out); )*
            }
            fn decode(r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
                Ok(Self { $( $field: <$ty as RosWire>::decode(r)?, )* })
            }
        }
    };
}

/// Implement [`RosMessage`] for `$name` with its ROS type name and the build-time constants.
macro_rules! ros_message {
    ($name:ty, $ty:literal, $md5:path, $def:path) => {
        impl RosMessage for $name {
            const TYPE: &'static str = $ty;
            const MD5: &'static str = $md5;
            const DEFINITION: &'static str = $def;
        }
    };
}

/// Row-major 6×6 covariance of (x, y, z, rot X, rot Y, rot Z), as in `geometry_msgs`.
pub type Covariance6 = [f64; 36];

/// `std_msgs` types.
pub mod std_msgs {
    use super::*;

    ros_struct! {
        /// `std_msgs/Header`: sequence number, timestamp and coordinate frame of stamped data.
        #[derive(Default)]
        pub struct Header {
            /// Consecutively increasing id (set by the publisher, often 0).
            pub seq: u32,
            /// Time of the data.
            pub stamp: RosTime,
            /// Frame the data is expressed in.
            pub frame_id: String,
        }
    }
    ros_message!(
        Header,
        "std_msgs/Header",
        g::STD_MSGS_HEADER_MD5,
        g::STD_MSGS_HEADER_DEFINITION
    );
}

/// `geometry_msgs` types.
pub mod geometry_msgs {
    use super::std_msgs::Header;
    use super::*;

    ros_struct! {
        /// `geometry_msgs/Point`: a position in free space, metres.
        #[derive(Default, Copy)]
        pub struct Point {
            /// x.
            pub x: f64,
            /// y.
            pub y: f64,
            /// z.
            pub z: f64,
        }
    }
    ros_message!(
        Point,
        "geometry_msgs/Point",
        g::GEOMETRY_MSGS_POINT_MD5,
        g::GEOMETRY_MSGS_POINT_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/Vector3`: a direction or a velocity.
        #[derive(Default, Copy)]
        pub struct Vector3 {
            /// x.
            pub x: f64,
            /// y.
            pub y: f64,
            /// z.
            pub z: f64,
        }
    }
    ros_message!(
        Vector3,
        "geometry_msgs/Vector3",
        g::GEOMETRY_MSGS_VECTOR3_MD5,
        g::GEOMETRY_MSGS_VECTOR3_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/Quaternion`: an orientation (x, y, z, w). `Default` is all zeros, as
        /// in rospy/roscpp; see [`Quaternion::IDENTITY`].
        #[derive(Default, Copy)]
        pub struct Quaternion {
            /// x.
            pub x: f64,
            /// y.
            pub y: f64,
            /// z.
            pub z: f64,
            /// w.
            pub w: f64,
        }
    }
    ros_message!(
        Quaternion,
        "geometry_msgs/Quaternion",
        g::GEOMETRY_MSGS_QUATERNION_MD5,
        g::GEOMETRY_MSGS_QUATERNION_DEFINITION
    );

    impl Quaternion {
        /// The identity rotation.
        pub const IDENTITY: Self = Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        };
    }

    ros_struct! {
        /// `geometry_msgs/Pose`: position and orientation.
        #[derive(Default, Copy)]
        pub struct Pose {
            /// Position.
            pub position: Point,
            /// Orientation.
            pub orientation: Quaternion,
        }
    }
    ros_message!(
        Pose,
        "geometry_msgs/Pose",
        g::GEOMETRY_MSGS_POSE_MD5,
        g::GEOMETRY_MSGS_POSE_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/PoseStamped`: a pose with frame and timestamp (what mocap drivers such
        /// as vrpn_client_ros publish, and what `move_base_simple/goal` takes).
        #[derive(Default)]
        pub struct PoseStamped {
            /// Frame and time.
            pub header: Header,
            /// The pose.
            pub pose: Pose,
        }
    }
    ros_message!(
        PoseStamped,
        "geometry_msgs/PoseStamped",
        g::GEOMETRY_MSGS_POSESTAMPED_MD5,
        g::GEOMETRY_MSGS_POSESTAMPED_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/Twist`: linear and angular velocity.
        #[derive(Default, Copy)]
        pub struct Twist {
            /// Linear velocity, m/s.
            pub linear: Vector3,
            /// Angular velocity, rad/s.
            pub angular: Vector3,
        }
    }
    ros_message!(
        Twist,
        "geometry_msgs/Twist",
        g::GEOMETRY_MSGS_TWIST_MD5,
        g::GEOMETRY_MSGS_TWIST_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/TwistStamped`: a twist with frame and timestamp.
        #[derive(Default)]
        pub struct TwistStamped {
            /// Frame and time.
            pub header: Header,
            /// The twist.
            pub twist: Twist,
        }
    }
    ros_message!(
        TwistStamped,
        "geometry_msgs/TwistStamped",
        g::GEOMETRY_MSGS_TWISTSTAMPED_MD5,
        g::GEOMETRY_MSGS_TWISTSTAMPED_DEFINITION
    );

    ros_struct! {
        /// `geometry_msgs/PoseWithCovariance`: a pose with its 6×6 covariance.
        #[derive(Copy)]
        pub struct PoseWithCovariance {
            /// The pose.
            pub pose: Pose,
            /// Row-major covariance.
            pub covariance: Covariance6,
        }
    }
    ros_message!(
        PoseWithCovariance,
        "geometry_msgs/PoseWithCovariance",
        g::GEOMETRY_MSGS_POSEWITHCOVARIANCE_MD5,
        g::GEOMETRY_MSGS_POSEWITHCOVARIANCE_DEFINITION
    );

    impl Default for PoseWithCovariance {
        fn default() -> Self {
            Self {
                pose: Pose::default(),
                covariance: [0.0; 36],
            }
        }
    }

    ros_struct! {
        /// `geometry_msgs/TwistWithCovariance`: a twist with its 6×6 covariance.
        #[derive(Copy)]
        pub struct TwistWithCovariance {
            /// The twist.
            pub twist: Twist,
            /// Row-major covariance.
            pub covariance: Covariance6,
        }
    }
    ros_message!(
        TwistWithCovariance,
        "geometry_msgs/TwistWithCovariance",
        g::GEOMETRY_MSGS_TWISTWITHCOVARIANCE_MD5,
        g::GEOMETRY_MSGS_TWISTWITHCOVARIANCE_DEFINITION
    );

    impl Default for TwistWithCovariance {
        fn default() -> Self {
            Self {
                twist: Twist::default(),
                covariance: [0.0; 36],
            }
        }
    }
}

/// `nav_msgs` types.
pub mod nav_msgs {
    use super::geometry_msgs::{PoseWithCovariance, TwistWithCovariance};
    use super::std_msgs::Header;
    use super::*;

    ros_struct! {
        /// `nav_msgs/Odometry`: pose (in `header.frame_id`) and twist (in `child_frame_id`), as
        /// mocap_optitrack and most robot bases publish.
        #[derive(Default)]
        pub struct Odometry {
            /// Frame of the pose and time.
            pub header: Header,
            /// Frame of the twist.
            pub child_frame_id: String,
            /// Pose estimate.
            pub pose: PoseWithCovariance,
            /// Velocity estimate.
            pub twist: TwistWithCovariance,
        }
    }
    ros_message!(
        Odometry,
        "nav_msgs/Odometry",
        g::NAV_MSGS_ODOMETRY_MD5,
        g::NAV_MSGS_ODOMETRY_DEFINITION
    );
}

/// UMBRELLA's own messages (catkin package `umbrella_msgs` under `ros1_bridge/msg/`).
pub mod umbrella_msgs {
    use super::geometry_msgs::Point;
    use super::std_msgs::Header;
    use super::*;

    /// What a [`Dispatch`] asks a robot to do (the `kind` constants of `Dispatch.msg`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    #[repr(u8)]
    pub enum DispatchKind {
        /// Go to `goal` (the predicted position of `target`).
        GoTo = 0,
        /// Perform `action` at `target` with `group`.
        Perform = 1,
        /// Wait at `goal` until all of `group` has arrived.
        WaitForGroup = 2,
        /// Stop and hold position.
        Hold = 3,
        /// Nothing to do.
        Idle = 4,
    }

    impl TryFrom<u8> for DispatchKind {
        type Error = u8;
        fn try_from(v: u8) -> Result<Self, u8> {
            Ok(match v {
                0 => Self::GoTo,
                1 => Self::Perform,
                2 => Self::WaitForGroup,
                3 => Self::Hold,
                4 => Self::Idle,
                other => return Err(other),
            })
        }
    }

    ros_struct! {
        /// `umbrella_msgs/Dispatch`: one instruction from the executor to one robot.
        #[derive(Default)]
        pub struct Dispatch {
            /// Time of issue and the frame of `goal`.
            pub header: Header,
            /// Robot addressed.
            pub robot: String,
            /// Plan that produced it.
            pub plan_id: u32,
            /// One of the `Dispatch::*` kind constants (see [`Dispatch::kind`]).
            pub kind: u8,
            /// Target name (empty when none).
            pub target: String,
            /// Action name for `PERFORM` (empty otherwise).
            pub action: String,
            /// Goal position in the scene frame, metres.
            pub goal: Point,
            /// Robots collaborating on the subtask.
            pub group: Vec<String>,
            /// Subtask of the R-poset served.
            pub subtask_id: u32,
        }
    }
    ros_message!(
        Dispatch,
        "umbrella_msgs/Dispatch",
        g::UMBRELLA_MSGS_DISPATCH_MD5,
        g::UMBRELLA_MSGS_DISPATCH_DEFINITION
    );

    impl Dispatch {
        /// Kind constant: go to the goal.
        pub const GO_TO: u8 = DispatchKind::GoTo as u8;
        /// Kind constant: perform an action.
        pub const PERFORM: u8 = DispatchKind::Perform as u8;
        /// Kind constant: wait for the group.
        pub const WAIT_FOR_GROUP: u8 = DispatchKind::WaitForGroup as u8;
        /// Kind constant: hold position.
        pub const HOLD: u8 = DispatchKind::Hold as u8;
        /// Kind constant: idle.
        pub const IDLE: u8 = DispatchKind::Idle as u8;

        /// The kind as an enum; `Err(raw)` for values this version does not know.
        pub fn kind(&self) -> Result<DispatchKind, u8> {
            DispatchKind::try_from(self.kind)
        }
    }

    ros_struct! {
        /// `umbrella_msgs/PlanSummary`: the plan being executed and its risk score.
        #[derive(Default)]
        pub struct PlanSummary {
            /// Time the plan was adopted.
            pub header: Header,
            /// Plan id (increases with every replan).
            pub plan_id: u32,
            /// Planner that produced it.
            pub planner: String,
            /// Tasks covered.
            pub task_ids: Vec<u32>,
            /// Number of subtasks assigned.
            pub subtask_count: u32,
            /// Robots with work.
            pub robots: Vec<String>,
            /// CVaR level.
            pub alpha: f64,
            /// CVaR of the sampled average makespan, seconds.
            pub cvar_makespan: f64,
            /// Mean sampled average makespan, seconds.
            pub mean_makespan: f64,
            /// Number of target samples scored.
            pub samples: u32,
            /// Planning wall-clock time, seconds.
            pub planning_time: f64,
        }
    }
    ros_message!(
        PlanSummary,
        "umbrella_msgs/PlanSummary",
        g::UMBRELLA_MSGS_PLANSUMMARY_MD5,
        g::UMBRELLA_MSGS_PLANSUMMARY_DEFINITION
    );

    ros_struct! {
        /// `umbrella_msgs/TaskEvent`: a task or subtask changed state.
        #[derive(Default)]
        pub struct TaskEvent {
            /// Time of the event.
            pub header: Header,
            /// Task concerned.
            pub task_id: u32,
            /// One of the `TaskEvent::*` constants.
            pub kind: u8,
            /// Subtask for `SUBTASK_DONE`.
            pub subtask_id: u32,
            /// Robot involved (may be empty).
            pub robot: String,
            /// Human-readable detail.
            pub detail: String,
        }
    }
    ros_message!(
        TaskEvent,
        "umbrella_msgs/TaskEvent",
        g::UMBRELLA_MSGS_TASKEVENT_MD5,
        g::UMBRELLA_MSGS_TASKEVENT_DEFINITION
    );

    impl TaskEvent {
        /// The task was submitted.
        pub const SUBMITTED: u8 = 0;
        /// Work on the task started.
        pub const STARTED: u8 = 1;
        /// A subtask finished.
        pub const SUBTASK_DONE: u8 = 2;
        /// The task is complete.
        pub const COMPLETED: u8 = 3;
        /// The task was cancelled.
        pub const CANCELLED: u8 = 4;
        /// The task failed.
        pub const FAILED: u8 = 5;
        /// The task was replanned.
        pub const REPLANNED: u8 = 6;
        /// Planning failed: the robots are held and the planner retries every step.
        pub const HOLDING: u8 = 7;
        /// Planning works again after [`TaskEvent::HOLDING`].
        pub const RESUMED: u8 = 8;
        /// A target is not observed yet; its subtasks wait.
        pub const TARGET_AWAITED: u8 = 9;
        /// A target's pose jumped (swap or teleport); its track restarts.
        pub const TARGET_JUMPED: u8 = 10;
    }

    /// md5sum of service `umbrella_msgs/SubmitTask`.
    pub const SUBMIT_TASK_SRV_MD5: &str = g::UMBRELLA_MSGS_SUBMITTASK_MD5;
    /// md5sum of service `umbrella_msgs/CancelTask`.
    pub const CANCEL_TASK_SRV_MD5: &str = g::UMBRELLA_MSGS_CANCELTASK_MD5;
    /// md5sum of service `umbrella_msgs/ListTasks`.
    pub const LIST_TASKS_SRV_MD5: &str = g::UMBRELLA_MSGS_LISTTASKS_MD5;
}

/// More `std_msgs` types (used by the live node).
pub mod std_msgs_extra {
    use super::*;

    ros_struct! {
        /// `std_msgs/String`.
        #[derive(Default)]
        pub struct StringMsg {
            /// The text.
            pub data: String,
        }
    }
    ros_message!(
        StringMsg,
        "std_msgs/String",
        g::STD_MSGS_STRING_MD5,
        g::STD_MSGS_STRING_DEFINITION
    );

    ros_struct! {
        /// `std_msgs/ColorRGBA`: components in [0, 1].
        #[derive(Default, Copy)]
        pub struct ColorRGBA {
            /// Red.
            pub r: f32,
            /// Green.
            pub g: f32,
            /// Blue.
            pub b: f32,
            /// Alpha.
            pub a: f32,
        }
    }
    ros_message!(
        ColorRGBA,
        "std_msgs/ColorRGBA",
        g::STD_MSGS_COLORRGBA_MD5,
        g::STD_MSGS_COLORRGBA_DEFINITION
    );
}

/// `visualization_msgs` types (rviz markers).
pub mod visualization_msgs {
    use super::geometry_msgs::{Point, Pose, Vector3};
    use super::std_msgs::Header;
    use super::std_msgs_extra::ColorRGBA;
    use super::*;
    use crate::wire::RosDuration;

    ros_struct! {
        /// `visualization_msgs/Marker`: one rviz shape.
        #[derive(Default)]
        pub struct Marker {
            /// Frame and time.
            pub header: Header,
            /// Namespace (with `id`, the marker's identity).
            pub ns: String,
            /// Id within the namespace.
            pub id: i32,
            /// Shape (`Marker::SPHERE`, …).
            pub type_: i32,
            /// `Marker::ADD`, `DELETE`, `DELETEALL`.
            pub action: i32,
            /// Pose.
            pub pose: Pose,
            /// Size, metres.
            pub scale: Vector3,
            /// Colour.
            pub color: ColorRGBA,
            /// Lifetime (zero: forever).
            pub lifetime: RosDuration,
            /// Re-transform every frame.
            pub frame_locked: bool,
            /// Points of line and list shapes.
            pub points: Vec<Point>,
            /// Per-point colours (empty or one per point).
            pub colors: Vec<ColorRGBA>,
            /// Text of text markers.
            pub text: String,
            /// Mesh URL of mesh markers.
            pub mesh_resource: String,
            /// Use the mesh's own materials.
            pub mesh_use_embedded_materials: bool,
        }
    }
    ros_message!(
        Marker,
        "visualization_msgs/Marker",
        g::VISUALIZATION_MSGS_MARKER_MD5,
        g::VISUALIZATION_MSGS_MARKER_DEFINITION
    );

    impl Marker {
        /// Shape: arrow.
        pub const ARROW: i32 = 0;
        /// Shape: cube.
        pub const CUBE: i32 = 1;
        /// Shape: sphere.
        pub const SPHERE: i32 = 2;
        /// Shape: cylinder.
        pub const CYLINDER: i32 = 3;
        /// Shape: line strip through `points`.
        pub const LINE_STRIP: i32 = 4;
        /// Shape: text facing the viewer.
        pub const TEXT_VIEW_FACING: i32 = 9;
        /// Action: add or modify.
        pub const ADD: i32 = 0;
        /// Action: delete this marker.
        pub const DELETE: i32 = 2;
        /// Action: delete every marker.
        pub const DELETEALL: i32 = 3;
    }

    ros_struct! {
        /// `visualization_msgs/MarkerArray`.
        #[derive(Default)]
        pub struct MarkerArray {
            /// The markers.
            pub markers: Vec<Marker>,
        }
    }
    ros_message!(
        MarkerArray,
        "visualization_msgs/MarkerArray",
        g::VISUALIZATION_MSGS_MARKERARRAY_MD5,
        g::VISUALIZATION_MSGS_MARKERARRAY_DEFINITION
    );
}

/// `diagnostic_msgs` types (`/diagnostics`).
pub mod diagnostic_msgs {
    use super::std_msgs::Header;
    use super::*;

    ros_struct! {
        /// `diagnostic_msgs/KeyValue`.
        #[derive(Default)]
        pub struct KeyValue {
            /// Label.
            pub key: String,
            /// Value.
            pub value: String,
        }
    }
    ros_message!(
        KeyValue,
        "diagnostic_msgs/KeyValue",
        g::DIAGNOSTIC_MSGS_KEYVALUE_MD5,
        g::DIAGNOSTIC_MSGS_KEYVALUE_DEFINITION
    );

    ros_struct! {
        /// `diagnostic_msgs/DiagnosticStatus`: one component's state.
        #[derive(Default)]
        pub struct DiagnosticStatus {
            /// `OK`, `WARN`, `ERROR` or `STALE`.
            pub level: u8,
            /// Component.
            pub name: String,
            /// Summary.
            pub message: String,
            /// Hardware id.
            pub hardware_id: String,
            /// Values.
            pub values: Vec<KeyValue>,
        }
    }
    ros_message!(
        DiagnosticStatus,
        "diagnostic_msgs/DiagnosticStatus",
        g::DIAGNOSTIC_MSGS_DIAGNOSTICSTATUS_MD5,
        g::DIAGNOSTIC_MSGS_DIAGNOSTICSTATUS_DEFINITION
    );

    impl DiagnosticStatus {
        /// Level: fine.
        pub const OK: u8 = 0;
        /// Level: warning.
        pub const WARN: u8 = 1;
        /// Level: error.
        pub const ERROR: u8 = 2;
        /// Level: no data.
        pub const STALE: u8 = 3;
    }

    ros_struct! {
        /// `diagnostic_msgs/DiagnosticArray`.
        #[derive(Default)]
        pub struct DiagnosticArray {
            /// Time.
            pub header: Header,
            /// Components.
            pub status: Vec<DiagnosticStatus>,
        }
    }
    ros_message!(
        DiagnosticArray,
        "diagnostic_msgs/DiagnosticArray",
        g::DIAGNOSTIC_MSGS_DIAGNOSTICARRAY_MD5,
        g::DIAGNOSTIC_MSGS_DIAGNOSTICARRAY_DEFINITION
    );
}

/// Requests and responses of the `umbrella_msgs` services (wire codec only: services are
/// typed by the service md5sum, [`umbrella_msgs::SUBMIT_TASK_SRV_MD5`] and friends).
pub mod umbrella_srvs {
    use super::*;

    ros_struct! {
        /// `umbrella_msgs/SubmitTask` request.
        #[derive(Default)]
        pub struct SubmitTaskRequest {
            /// Co-safe LTL formula.
            pub formula: String,
            /// Larger is more urgent.
            pub priority: i32,
        }
    }
    ros_struct! {
        /// `umbrella_msgs/SubmitTask` response.
        #[derive(Default)]
        pub struct SubmitTaskResponse {
            /// Whether the task was accepted.
            pub accepted: bool,
            /// Its id, when accepted.
            pub task_id: u32,
            /// The parse or validation error otherwise.
            pub error: String,
        }
    }
    ros_struct! {
        /// `umbrella_msgs/CancelTask` request.
        #[derive(Default)]
        pub struct CancelTaskRequest {
            /// Task to cancel.
            pub task_id: u32,
        }
    }
    ros_struct! {
        /// `umbrella_msgs/CancelTask` response.
        #[derive(Default)]
        pub struct CancelTaskResponse {
            /// Whether it was cancelled.
            pub cancelled: bool,
            /// Why not.
            pub error: String,
        }
    }
    /// `umbrella_msgs/ListTasks` request (empty).
    #[derive(Debug, Clone, Default, PartialEq)]
    pub struct ListTasksRequest;

    impl RosWire for ListTasksRequest {
        const MIN_WIRE_SIZE: usize = 0;
        fn encode(&self, _out: &mut Vec<u8>) {}
        fn decode(_r: &mut WireReader<'_>) -> Result<Self, RosDecodeError> {
            Ok(Self)
        }
    }
    ros_struct! {
        /// `umbrella_msgs/ListTasks` response: parallel arrays.
        #[derive(Default)]
        pub struct ListTasksResponse {
            /// Ids.
            pub task_ids: Vec<u32>,
            /// Formulas.
            pub formulas: Vec<String>,
            /// Priorities.
            pub priorities: Vec<i32>,
            /// States.
            pub states: Vec<String>,
        }
    }

    /// Decodes a whole request or response of type `T` (trailing bytes are an error).
    pub fn decode_all<T: RosWire>(bytes: &[u8], what: &'static str) -> Result<T, RosDecodeError> {
        let mut r = WireReader::new(bytes, what);
        let v = T::decode(&mut r)?;
        r.finish()?;
        Ok(v)
    }

    /// Encodes a request or response.
    pub fn encode<T: RosWire>(v: &T) -> Vec<u8> {
        let mut out = Vec::new();
        v.encode(&mut out);
        out
    }
}
