//! The loop's contract with the world: what it sends ([`Command`]), what it receives
//! ([`Observation`], checked against the scene), what it reports ([`RunEvent`]), and the
//! [`Link`] trait that the simulated world, the bridges and replay implement.

use nalgebra::Point2;

use super::ReplanEvent;
use crate::predict::Forecast;
use crate::scene::Scenario;

/// What a robot is told to do now.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Nothing to do: hold position.
    Idle,
    /// Go to target `target` for subtask `subtask`.
    GoTo {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
    },
    /// At the target: wait for the rest of the group (stay with the target).
    Wait {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
    },
    /// Perform `action` on `target` (stay with the target).
    Perform {
        /// Target index.
        target: usize,
        /// Mission subtask index.
        subtask: usize,
        /// The robot's action in the collaboration.
        action: String,
    },
}

impl Command {
    /// The target the robot should be at, if any.
    pub fn target(&self) -> Option<usize> {
        match self {
            Command::Idle => None,
            Command::GoTo { target, .. }
            | Command::Wait { target, .. }
            | Command::Perform { target, .. } => Some(*target),
        }
    }
}

/// One step of observations.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Observation {
    /// Robot positions (None: no fresh data, the robot is held).
    pub robots: Vec<Option<Point2<f64>>>,
    /// Target positions (None: no fresh data; the last one is repeated).
    pub targets: Vec<Option<Point2<f64>>>,
    /// Observation propositions that hold now (e.g. `poacher`).
    pub events: Vec<String>,
    /// Robots that failed at this step.
    pub failures: Vec<usize>,
    /// Tasks submitted at run time: (name, formula, priority).
    pub submissions: Vec<(String, String, f64)>,
    /// Names of released tasks cancelled now: their pending subtasks are dropped from the plan
    /// (subtasks in progress finish), and the mission no longer waits for them.
    pub cancellations: Vec<String>,
}

/// An observation that does not fit the scene (a link's bug or a malformed recording).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// Not one position slot per robot or per target.
    #[error(
        "observation at t = {time} s has {got} {what} slots, but scene `{scene}` has {want} {what}s"
    )]
    Count {
        /// Mission time.
        time: f64,
        /// `robot` or `target`.
        what: &'static str,
        /// Slots in the observation.
        got: usize,
        /// Robots or targets in the scene.
        want: usize,
        /// Scene name.
        scene: String,
    },
    /// A position with a NaN or infinite coordinate.
    #[error("observation at t = {time} s: {what} `{name}` has a non-finite position ({x}, {y})")]
    NonFinite {
        /// Mission time.
        time: f64,
        /// `robot` or `target`.
        what: &'static str,
        /// Its scene name.
        name: String,
        /// x coordinate.
        x: f64,
        /// y coordinate.
        y: f64,
    },
    /// A robot failure naming no robot of the scene.
    #[error(
        "observation at t = {time} s: robot failure {index} names no robot (scene `{scene}` has {count})"
    )]
    FailureIndex {
        /// Mission time.
        time: f64,
        /// The index given.
        index: usize,
        /// Robots in the scene.
        count: usize,
        /// Scene name.
        scene: String,
    },
}

impl Observation {
    /// Checks that the observation at `time` fits `scenario`: one slot per robot and per
    /// target, finite positions, failures naming robots of the scene.
    pub fn check(&self, scenario: &Scenario, time: f64) -> Result<(), ObservationError> {
        let count = |what, got, want| ObservationError::Count {
            time,
            what,
            got,
            want,
            scene: scenario.name.clone(),
        };
        if self.robots.len() != scenario.robots.len() {
            return Err(count("robot", self.robots.len(), scenario.robots.len()));
        }
        if self.targets.len() != scenario.targets.len() {
            return Err(count("target", self.targets.len(), scenario.targets.len()));
        }
        let names = scenario
            .robots
            .iter()
            .map(|r| ("robot", &r.name))
            .chain(scenario.targets.iter().map(|t| ("target", &t.name)));
        for ((what, name), p) in names.zip(self.robots.iter().chain(&self.targets)) {
            if let Some(p) = p
                && !(p.x.is_finite() && p.y.is_finite())
            {
                return Err(ObservationError::NonFinite {
                    time,
                    what,
                    name: name.clone(),
                    x: p.x,
                    y: p.y,
                });
            }
        }
        if let Some(&index) = self.failures.iter().find(|&&n| n >= scenario.robots.len()) {
            return Err(ObservationError::FailureIndex {
                time,
                index,
                count: scenario.robots.len(),
                scene: scenario.name.clone(),
            });
        }
        Ok(())
    }
}

/// Why a link could not dispatch or observe. Where an underlying error caused it, it is the
/// [`source`](std::error::Error::source) (shown after the text by `{:#}`), not part of the text.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// Ctrl-C was pressed (between steps, or while a bridge waited for mocap).
    #[error("link: interrupted by Ctrl-C")]
    Interrupted,
    /// Mocap clock: no input message came for the idle timeout while the link waited for a
    /// step.
    #[error("link: mocap clock: no {inputs} for {idle_s:.0} s while waiting for t = {time:.2} s")]
    MocapSilent {
        /// What was awaited, e.g. `message on the pose topics`.
        inputs: String,
        /// The idle timeout, s.
        idle_s: f64,
        /// The step's mission time.
        time: f64,
    },
    /// The middleware stopped delivering messages (its node or receiver is gone).
    #[error("link: the {bus} stopped delivering messages")]
    Disconnected {
        /// What stopped, e.g. `ROS node`.
        bus: &'static str,
    },
    /// The bus transport failed (sending, receiving, decoding its frames).
    #[error("link: the {bus} transport failed")]
    Transport {
        /// The bus, e.g. `lcm`.
        bus: &'static str,
        /// The bridge's own error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Writing the run's recording failed; the run ends rather than go on unrecorded.
    #[error("link: {file} failed")]
    Recording {
        /// Which recording: `recording` (run.mcap) or `bag recording`.
        file: &'static str,
        /// The writer's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// Replay: the replayed run asked for an observation past the recorded run's end.
    #[error(
        "link: the recording has no observation for t = {time} s: the replayed run went on \
         past the recorded one ({steps} steps)"
    )]
    RecordingEnded {
        /// The requested mission time.
        time: f64,
        /// Steps recorded.
        steps: usize,
    },
}

/// Something the loop decided or saw, reported to the link (bridges publish it, recorders
/// write it, replay compares it).
#[derive(Debug, Clone, Copy)]
pub enum RunEvent<'e> {
    /// A task was released (timed, by a rule, or submitted at run time).
    Released {
        /// Mission time.
        time: f64,
        /// Task name.
        task: &'e str,
        /// Formula text.
        formula: &'e str,
    },
    /// A task submitted at run time was rejected.
    Rejected {
        /// Mission time.
        time: f64,
        /// Task name.
        task: &'e str,
        /// Why (e.g. the parse error with its column).
        error: &'e str,
    },
    /// Forecasts used by a search.
    Forecasts {
        /// Mission time.
        time: f64,
        /// One per target.
        forecasts: &'e [Forecast],
    },
    /// A replanning happened; `plan` is the plan in force afterwards, in execution order:
    /// (mission subtask, robots with their actions).
    Replanned {
        /// The event.
        event: &'e ReplanEvent,
        /// The plan in force.
        plan: &'e [(usize, Vec<(usize, String)>)],
    },
    /// A subtask started.
    Started {
        /// Mission time.
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: &'e str,
        /// Its robots.
        robots: &'e [usize],
    },
    /// A subtask finished.
    Completed {
        /// Mission time.
        time: f64,
        /// Mission subtask index.
        subtask: usize,
        /// Its proposition.
        proposition: &'e str,
        /// Its robots.
        robots: &'e [usize],
    },
    /// A robot failed.
    Failed {
        /// Mission time.
        time: f64,
        /// Robot index.
        robot: usize,
    },
    /// Planning failed (live runs, [`PlanningFailure::Hold`]): robots not performing a subtask
    /// hold where they are and the loop tries again every step. Reported when holding starts
    /// and whenever the reason changes.
    Holding {
        /// Mission time.
        time: f64,
        /// Why planning failed.
        reason: &'e str,
    },
    /// Planning succeeded again after [`RunEvent::Holding`].
    Resumed {
        /// Mission time.
        time: f64,
        /// How long the robots were held, s.
        held_for: f64,
    },
    /// A moving target's first real position arrived (until then its subtasks wait).
    TargetAcquired {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
    },
    /// Subtasks wait because their target has not been observed yet (reported once per target).
    TargetAwaited {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// Pending subtasks on it.
        subtasks: usize,
    },
    /// A target moved faster than its plausible top speed allows (a mocap swap or a
    /// teleport): its history, and so its velocity estimate, restart at the new position.
    TargetJumped {
        /// Mission time.
        time: f64,
        /// Target index.
        target: usize,
        /// The implied speed, m/s.
        speed: f64,
        /// The plausible top speed, m/s.
        limit: f64,
    },
}

/// The loop's only window on the world.
pub trait Link {
    /// Sends every robot its command for the step starting at `time`.
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError>;
    /// Advances to `time` (waits in real time, or simulates) and observes.
    fn observe(&mut self, time: f64) -> Result<Observation, LinkError>;
    /// Hears what the loop decided; the default ignores it.
    fn report(&mut self, _event: &RunEvent<'_>) {}
}
