//! The simulated world: true target trajectories from the scene's generative model and robots
//! that pursue what they were told to reach.

use nalgebra::Point2;

use super::{Command, Link, LinkError, Observation};
use crate::batch;
use crate::scene::{Mobility, Scenario};
use gpu_rollouts::ObstacleMap;

/// The simulated world: true target trajectories from the scene's generative model, robots
/// moving at max speed toward where their commanded target was at the start of the step
/// (pursuit of what was observed; ground robots around obstacles).
pub struct SimWorld {
    scenario: Scenario,
    truth: Vec<Vec<Point2<f64>>>,
    robots: Vec<Point2<f64>>,
    alive: Vec<bool>,
    commands: Vec<Command>,
    failures: Vec<(usize, f64)>,
    map: ObstacleMap,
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
        SimWorld {
            truth: crate::predict::trajectory::world_trajectories_with(
                scenario,
                seed,
                steps,
                speed_factor,
            ),
            robots: scenario.robots.iter().map(|r| r.initial).collect(),
            alive: vec![true; scenario.robots.len()],
            commands: vec![Command::Idle; scenario.robots.len()],
            failures,
            map: batch::obstacle_map(scenario),
            scenario: scenario.clone(),
            last_time: 0.0,
        }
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

    fn step_robot(&mut self, n: usize, goal: Point2<f64>, dt: f64) {
        let p = self.robots[n];
        let speed = self.scenario.robot_type(n).max_speed;
        let ground = self.scenario.robot_type(n).mobility == Mobility::Ground;
        let (pf, gf) = ([p.x as f32, p.y as f32], [goal.x as f32, goal.y as f32]);
        let waypoint = if ground && !self.map.visible(pf, gf) {
            let from_goal = self.map.from_source(gf);
            self.map
                .nodes
                .iter()
                .enumerate()
                .filter(|(_, node)| {
                    self.map.visible(pf, **node)
                        && gpu_rollouts::obstacle_map::distance(pf, **node) > 1e-3
                })
                .min_by(|a, b| {
                    let da =
                        gpu_rollouts::obstacle_map::distance(pf, *a.1) + from_goal.to_node[a.0];
                    let db =
                        gpu_rollouts::obstacle_map::distance(pf, *b.1) + from_goal.to_node[b.0];
                    da.total_cmp(&db)
                })
                .map_or(goal, |(_, n)| Point2::new(n[0] as f64, n[1] as f64))
        } else {
            goal
        };
        let d = waypoint - p;
        let step = speed * dt;
        self.robots[n] = if d.norm() <= step {
            waypoint
        } else {
            p + d * (step / d.norm())
        };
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
                if let Some(m) = self.commands[n].target() {
                    // Toward where the target was seen at the start of the step: a robot
                    // does not know where it will be.
                    let goal = self.target_at(m, time - dt);
                    self.step_robot(n, goal, dt);
                }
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
                .map(|n| self.alive[n].then_some(self.robots[n]))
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
