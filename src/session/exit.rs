//! How `umbrella` ends on an error: exit status 2 when the input is at fault (a flag, a scene,
//! a formula, a map, a recording: something the user can fix and run again), 1 when the run
//! itself failed (planning, the transport, the GPU, a replay that diverged), and 130 after
//! Ctrl-C.

use planner::online::OnlineError;

use super::interrupt;

/// Exit status for bad input.
pub(crate) const BAD_INPUT: i32 = 2;
/// Exit status for a failure at run time.
pub(crate) const RUN_FAILED: i32 = 1;
/// Exit status after Ctrl-C (128 + SIGINT).
pub(crate) const INTERRUPTED: i32 = 130;

/// A failure at run time that is not a library error: a replay that diverged from its
/// recording, a benchmark that cannot measure what it was asked to.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct RunFailed(pub(crate) String);

/// The exit status for `error`.
pub(crate) fn exit_code(error: &anyhow::Error) -> i32 {
    if interrupt::was_pressed() {
        return INTERRUPTED;
    }
    let at_run_time = error.chain().any(|cause| {
        cause.is::<RunFailed>()
            || cause.is::<gpu_rollouts::GpuInitError>()
            || cause.is::<gpu_rollouts::BackendError>()
            || cause.is::<lcm_bridge::LcmError>()
            || cause.is::<ros1_bridge::node::NodeError>()
            || cause.is::<planner::online::LinkError>()
            || cause.is::<foxglove::FoxgloveError>()
            || cause.downcast_ref::<OnlineError>().is_some_and(|e| {
                matches!(
                    e,
                    OnlineError::Backend(_)
                        | OnlineError::Search(_)
                        | OnlineError::Link(_)
                        | OnlineError::Predictor(_)
                )
            })
    });
    if at_run_time { RUN_FAILED } else { BAD_INPUT }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_errors_exit_2_and_run_time_failures_exit_1() {
        let bad = anyhow::anyhow!("scene.toml:3:1: unknown field `robot`");
        assert_eq!(exit_code(&bad), BAD_INPUT);
        let task = planner::mission::TaskError {
            task: "t".into(),
            message: "bad".into(),
        };
        let e = anyhow::Error::from(OnlineError::Task(task)).context("run");
        assert_eq!(exit_code(&e), BAD_INPUT);
        let link = planner::online::LinkError::Disconnected { bus: "ROS node" };
        let e = anyhow::Error::from(OnlineError::Link(link)).context("bridge");
        assert_eq!(exit_code(&e), RUN_FAILED);
        let e = anyhow::Error::from(RunFailed("replay diverged".into()));
        assert_eq!(exit_code(&e), RUN_FAILED);
    }
}
