//! Rust types for the ROS 1 messages the bridge speaks, with their wire codec. The structs, their
//! constants, md5sums and full definitions are all generated at build time from the `.msg` and
//! `.srv` text under `ros1_bridge/msg/` (`build.rs`, `build_types.rs`); this file adds only what a
//! definition cannot say (an identity quaternion, the dispatch kind as an enum, service md5s).

use crate::generated as g;
#[allow(unused_imports)] // each package module takes what its generated types use
use crate::wire::{RosDecodeError, RosDuration, RosMessage, RosTime, RosWire, WireReader};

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

/// Includes the generated types of one package.
macro_rules! generated_types {
    ($file:literal) => {
        include!(concat!(env!("OUT_DIR"), "/", $file));
    };
}

/// `std_msgs` types.
pub mod std_msgs {
    use super::*;
    generated_types!("ros_types_std_msgs.rs");
}

/// `geometry_msgs` types.
pub mod geometry_msgs {
    use super::*;
    generated_types!("ros_types_geometry_msgs.rs");

    impl Quaternion {
        /// The identity rotation.
        pub const IDENTITY: Self = Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        };
    }
}

/// `nav_msgs` types.
pub mod nav_msgs {
    use super::*;
    generated_types!("ros_types_nav_msgs.rs");
}

/// `umbrella_msgs`: the planner's own messages.
pub mod umbrella_msgs {
    use super::*;
    generated_types!("ros_types_umbrella_msgs.rs");

    /// What a [`Dispatch`] asks a robot to do (the `kind` constants of `Dispatch.msg`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    #[repr(u8)]
    pub enum DispatchKind {
        /// Go to `goal` (the predicted position of `target`).
        GoTo = Dispatch::GO_TO,
        /// Perform `action` at `target` with `group`.
        Perform = Dispatch::PERFORM,
        /// Wait at `goal` until all of `group` has arrived.
        WaitForGroup = Dispatch::WAIT_FOR_GROUP,
        /// Stop and hold position.
        Hold = Dispatch::HOLD,
        /// Nothing to do.
        Idle = Dispatch::IDLE,
    }

    impl TryFrom<u8> for DispatchKind {
        type Error = u8;
        fn try_from(v: u8) -> Result<Self, u8> {
            Ok(match v {
                Dispatch::GO_TO => Self::GoTo,
                Dispatch::PERFORM => Self::Perform,
                Dispatch::WAIT_FOR_GROUP => Self::WaitForGroup,
                Dispatch::HOLD => Self::Hold,
                Dispatch::IDLE => Self::Idle,
                other => return Err(other),
            })
        }
    }

    impl Dispatch {
        /// The kind as an enum; `Err(raw)` for values this version does not know.
        pub fn kind(&self) -> Result<DispatchKind, u8> {
            DispatchKind::try_from(self.kind)
        }
    }

    /// md5sum of service `umbrella_msgs/SubmitTask`.
    pub const SUBMIT_TASK_SRV_MD5: &str = g::UMBRELLA_MSGS_SUBMITTASK_MD5;
    /// md5sum of service `umbrella_msgs/CancelTask`.
    pub const CANCEL_TASK_SRV_MD5: &str = g::UMBRELLA_MSGS_CANCELTASK_MD5;
    /// md5sum of service `umbrella_msgs/ListTasks`.
    pub const LIST_TASKS_SRV_MD5: &str = g::UMBRELLA_MSGS_LISTTASKS_MD5;
}

/// The `std_msgs` types the live node uses, under their former module.
pub mod std_msgs_extra {
    pub use super::std_msgs::{ColorRGBA, StringMsg};
}

/// `actionlib_msgs` types (the action protocol's goal ids and states).
pub mod actionlib_msgs {
    use super::*;
    generated_types!("ros_types_actionlib_msgs.rs");
}

/// `move_base_msgs` types (the `move_base` action a ROS 1 ground robot is driven with).
pub mod move_base_msgs {
    use super::*;
    generated_types!("ros_types_move_base_msgs.rs");
}

/// `visualization_msgs` types (rviz markers).
pub mod visualization_msgs {
    use super::*;
    generated_types!("ros_types_visualization_msgs.rs");
}

/// `diagnostic_msgs` types (`/diagnostics`).
pub mod diagnostic_msgs {
    use super::*;
    generated_types!("ros_types_diagnostic_msgs.rs");
}

/// Requests and responses of the `umbrella_msgs` services (wire codec only: services are
/// typed by the service md5sum, [`umbrella_msgs::SUBMIT_TASK_SRV_MD5`] and friends).
pub mod umbrella_srvs {
    use super::*;
    generated_types!("ros_srvs_umbrella_msgs.rs");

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
