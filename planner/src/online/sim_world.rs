//! The simulated world: true target trajectories from the scene's generative model and robots
//! that move by the execution model Eval uses (`gpu_rollouts::sim`).

use nalgebra::Point2;

use super::{Command, Link, LinkError, Observation};
use crate::batch;
use crate::scene::{Mobility, Scenario};
use gpu_rollouts::{Execution, ObstacleMap, Problem, RobotState, Sample, TargetTrack};

/// The simulated world: true target trajectories from the scene's generative model, and
/// robots that move by the execution model of `gpu_rollouts::sim` ([`Execution`]):
/// - a robot told to go to a target pursues it ([`Execution::Pursuit`], the default): every
///   step it moves at full speed toward where the target is at the start of the step, around
///   obstacles on the ground ([`gpu_rollouts::sim::pursuit_step`], the rule Eval uses);
/// - under [`Execution::Intercept`] it heads instead for where the arrival rule says it meets
///   the target's true path (a robot that knows the target's future);
/// - a robot waiting at its target or performing on it keeps station: it moves toward where
///   the target is at the end of the step.
///
/// `GoTo` carries no rendezvous point, so [`Execution::Rendezvous`] moves robots as pursuit.
pub struct SimWorld {
    scenario: Scenario,
    truth: Vec<Vec<Point2<f64>>>,
    robots: Vec<[f32; 2]>,
    alive: Vec<bool>,
    commands: Vec<Command>,
    failures: Vec<(usize, f64)>,
    map: ObstacleMap,
    execution: Execution,
    /// The world as a flat problem (true tracks, every robot), for the arrival rule under
    /// [`Execution::Intercept`].
    intercept: Option<Problem>,
    last_time: f64,
}

impl SimWorld {
    /// A world for `scenario` with target motion drawn from `seed`, over `steps` steps, and
    /// scheduled robot failures `(robot, time)`.
    pub fn new(
        scenario: &Scenario,
        seed: u64,
        steps: usize,
        failures: Vec<(usize, f64)>,
    ) -> SimWorld {
        SimWorld::with_speed_factor(scenario, seed, steps, failures, 1.0)
    }

    /// [`SimWorld::new`] with the targets moving `speed_factor` times as fast as the scene's
    /// model says (distribution shift: predictors and regions still assume the model).
    pub fn with_speed_factor(
        scenario: &Scenario,
        seed: u64,
        steps: usize,
        failures: Vec<(usize, f64)>,
        speed_factor: f64,
    ) -> SimWorld {
        let truth = crate::predict::trajectory::world_trajectories_with(
            scenario,
            seed,
            steps,
            speed_factor,
        );
        SimWorld::with_truth(scenario, truth, failures)
    }

    /// A world whose targets follow `truth` (one path per target, sampled at the scene's
    /// `dt`; past its end a target rests), with scheduled robot failures `(robot, time)`.
    pub fn with_truth(
        scenario: &Scenario,
        truth: Vec<Vec<Point2<f64>>>,
        failures: Vec<(usize, f64)>,
    ) -> SimWorld {
        SimWorld {
            truth,
            robots: scenario
                .robots
                .iter()
                .map(|r| [r.initial.x as f32, r.initial.y as f32])
                .collect(),
            alive: vec![true; scenario.robots.len()],
            commands: vec![Command::Idle; scenario.robots.len()],
            failures,
            map: batch::obstacle_map(scenario),
            scenario: scenario.clone(),
            execution: Execution::Pursuit,
            intercept: None,
            last_time: 0.0,
        }
    }

    /// The same world with robots moving by `execution` (see [`SimWorld`]).
    pub fn with_execution(mut self, execution: Execution) -> SimWorld {
        self.execution = execution;
        self.intercept = (execution == Execution::Intercept).then(|| self.flat_world());
        self
    }

    /// How robots move in this world.
    pub fn execution(&self) -> Execution {
        self.execution
    }

    /// The true trajectories (for the oracle predictor and reports).
    pub fn truth(&self) -> &[Vec<Point2<f64>>] {
        &self.truth
    }

    fn target_at(&self, m: usize, time: f64) -> Point2<f64> {
        let k = (time / self.scenario.params.dt).round().max(0.0) as usize;
        let tr = &self.truth[m];
        tr[k.min(tr.len() - 1)]
    }

    fn target_at_f32(&self, m: usize, time: f64) -> [f32; 2] {
        let p = self.target_at(m, time);
        [p.x as f32, p.y as f32]
    }

    /// The world as a flat problem from t = 0: the robots as they start, the true paths as
    /// tracks (no regions), no subtasks.
    fn flat_world(&self) -> Problem {
        let dt = self.scenario.params.dt;
        let targets = self
            .truth
            .iter()
            .map(|tr| {
                let path = tr.iter().map(|p| [p.x as f32, p.y as f32]).collect();
                TargetTrack::known(path, dt as f32)
            })
            .collect::<Vec<_>>();
        Problem {
            t0: 0.0,
            dt: dt as f32,
            proximity: self.scenario.params.proximity as f32,
            robots: (0..self.scenario.robots.len())
                .map(|n| {
                    let kind = self.scenario.robot_type(n);
                    RobotState {
                        speed: kind.max_speed as f32,
                        ground: kind.mobility == Mobility::Ground,
                        position: self.robots[n],
                        free_at: 0.0,
                    }
                })
                .collect(),
            subtasks: Vec::new(),
            groups: Vec::new(),
            sample_offsets: vec![[0.0, 0.0]; targets.len()],
            targets,
            obstacles: self.map.clone(),
            samples: 1,
            alpha: 1.0,
            epsilon: 0.0,
            rollout: Default::default(),
            execution: Execution::Intercept,
            sensing_radius: 0.0,
            plan_tracks: None,
            residual_paths: Vec::new(),
            sample_residuals: Vec::new(),
            tasks: Vec::new(),
        }
    }

    /// Moves robot `n` over the step that ends at `time` (`dt` long) by its command.
    fn move_robot(&mut self, n: usize, time: f64, dt: f64) {
        let Some(m) = self.commands[n].target() else {
            return;
        };
        let kind = self.scenario.robot_type(n);
        let (speed, ground) = (kind.max_speed as f32, kind.mobility == Mobility::Ground);
        let x = self.robots[n];
        let goal = match (&self.commands[n], &self.intercept) {
            // At the target: keep station on it.
            (Command::Wait { .. } | Command::Perform { .. }, _) => self.target_at_f32(m, time),
            // Toward where it meets the true path, as if it knew it.
            (Command::GoTo { .. }, Some(world)) => {
                let start = (time - dt) as f32;
                let met = gpu_rollouts::sim::arrival(world, n, x, start, m, Sample::NONE);
                self.target_at_f32(m, met as f64)
            }
            // Toward where the target was seen at the start of the step: a robot does not
            // know where it will be.
            _ => self.target_at_f32(m, time - dt),
        };
        self.robots[n] =
            gpu_rollouts::sim::pursuit_step(&self.map, ground, speed, dt as f32, x, goal);
    }
}

impl Link for SimWorld {
    fn dispatch(&mut self, _time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.commands = commands.to_vec();
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        let dt = time - self.last_time;
        self.last_time = time;
        let mut failures = Vec::new();
        for &(n, at) in &self.failures {
            if self.alive[n] && at <= time {
                self.alive[n] = false;
                failures.push(n);
            }
        }
        if dt > 0.0 {
            for n in 0..self.robots.len() {
                if !self.alive[n] {
                    continue;
                }
                self.move_robot(n, time, dt);
            }
        }
        let events = self
            .scenario
            .events
            .iter()
            .filter(|e| (e.at - time).abs() < 0.5 * self.scenario.params.dt)
            .flat_map(|e| e.observe.iter().cloned())
            .collect();
        Ok(Observation {
            robots: (0..self.robots.len())
                .map(|n| {
                    let [x, y] = self.robots[n];
                    self.alive[n].then_some(Point2::new(x as f64, y as f64))
                })
                .collect(),
            targets: (0..self.truth.len())
                .map(|m| Some(self.target_at(m, time)))
                .collect(),
            events,
            failures,
            submissions: Vec::new(),
            cancellations: Vec::new(),
        })
    }
}
