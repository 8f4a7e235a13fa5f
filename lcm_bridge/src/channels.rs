//! Channel names of the UMBRELLA protocol (a convention, not enforced).
//! Channel names are at most 63 bytes on the wire, so per-robot channels
//! leave `63 - prefix length` bytes for the robot name.

/// Drake's OptiTrack driver publishes `optitrack.optitrack_frame_t` here.
pub const OPTITRACK_FRAMES: &str = "OPTITRACK_FRAMES";
/// Prefix of per-robot `umbrella.dispatch_t` channels: `UMBRELLA_DISPATCH_<robot>`.
pub const DISPATCH_PREFIX: &str = "UMBRELLA_DISPATCH_";
/// Prefix of per-robot `umbrella.robot_status_t` channels: `UMBRELLA_ROBOT_STATUS_<robot>`.
pub const ROBOT_STATUS_PREFIX: &str = "UMBRELLA_ROBOT_STATUS_";
/// `umbrella.plan_summary_t`, on every (re)plan.
pub const PLAN: &str = "UMBRELLA_PLAN";
/// `umbrella.planner_status_t`, periodically.
pub const PLANNER_STATUS: &str = "UMBRELLA_PLANNER_STATUS";
/// `umbrella.task_request_t`, clients to planner.
pub const TASK_REQUEST: &str = "UMBRELLA_TASK_REQUEST";
/// `umbrella.task_reply_t`, planner to clients.
pub const TASK_REPLY: &str = "UMBRELLA_TASK_REPLY";
/// `umbrella.task_release_t`, when a task enters the system.
pub const TASK_RELEASE: &str = "UMBRELLA_TASK_RELEASE";
/// `umbrella.body_pose_t` channels start with this (`UMBRELLA_BODY_POSE`, `UMBRELLA_BODY_POSE_<name>`).
pub const BODY_POSE_PREFIX: &str = "UMBRELLA_BODY_POSE";
/// `umbrella.run_info_t`: how the bridge was started (for replay from a log).
pub const RUN_INFO: &str = "UMBRELLA_RUN_INFO";

/// `UMBRELLA_DISPATCH_<robot>`; `None` if longer than 63 bytes.
pub fn dispatch(robot: &str) -> Option<String> {
    join(DISPATCH_PREFIX, robot)
}

/// `UMBRELLA_ROBOT_STATUS_<robot>`; `None` if longer than 63 bytes.
pub fn robot_status(robot: &str) -> Option<String> {
    join(ROBOT_STATUS_PREFIX, robot)
}

fn join(prefix: &str, robot: &str) -> Option<String> {
    let c = format!("{prefix}{robot}");
    crate::packet::check_channel(&c).ok().map(|_| c)
}

#[cfg(test)]
mod tests {
    #[test]
    fn per_robot_channels() {
        assert_eq!(
            super::dispatch("uav1").as_deref(),
            Some("UMBRELLA_DISPATCH_uav1")
        );
        assert!(super::robot_status(&"r".repeat(50)).is_none());
    }
}
