//! The fleet: per robot, its last known position, whether it was ever seen, whether it is
//! alive, and its track; and the failures so far.

use nalgebra::Point2;

use super::RobotId;
use crate::scene::Scenario;

/// What the loop knows of one robot.
#[derive(Debug, Clone)]
pub struct RobotState {
    /// Last known position (the scene's initial one until observed).
    pub position: Point2<f64>,
    /// Whether a position was ever observed (unseen robots get no work).
    pub seen: bool,
    /// Whether it has not failed.
    pub alive: bool,
    /// Its position per step, for the report's plots.
    pub track: Vec<Point2<f64>>,
}

/// Every robot's [`RobotState`] and the failures so far.
#[derive(Debug, Clone)]
pub struct Fleet {
    robots: Vec<RobotState>,
    /// (robot name, time) of each failure, in order.
    failures: Vec<(String, f64)>,
}

impl Fleet {
    /// The scene's robots at their initial positions, alive and not seen yet.
    pub fn new(scenario: &Scenario) -> Self {
        Fleet {
            robots: scenario
                .robots
                .iter()
                .map(|r| RobotState {
                    position: r.initial,
                    seen: false,
                    alive: true,
                    track: Vec::new(),
                })
                .collect(),
            failures: Vec::new(),
        }
    }

    /// Number of robots.
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether the fleet has no robots.
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// Robot `n`'s state.
    pub fn get(&self, n: RobotId) -> &RobotState {
        &self.robots[n.0]
    }

    /// Robot `n`'s last known position.
    pub fn position(&self, n: RobotId) -> Point2<f64> {
        self.robots[n.0].position
    }

    /// Whether robot `n` has not failed.
    pub fn alive(&self, n: RobotId) -> bool {
        self.robots[n.0].alive
    }

    /// Whether robot `n` was ever observed.
    pub fn seen(&self, n: RobotId) -> bool {
        self.robots[n.0].seen
    }

    /// Takes the robot positions of one step (None: no fresh data); returns whether a robot
    /// was seen for the first time.
    pub fn observe(&mut self, positions: &[Option<Point2<f64>>]) -> bool {
        let mut newly = false;
        for (r, p) in self.robots.iter_mut().zip(positions) {
            if let Some(p) = p {
                r.position = *p;
                if !r.seen {
                    r.seen = true;
                    newly = true;
                }
            }
            r.track.push(r.position);
        }
        newly
    }

    /// Marks robot `n` (named `name`) failed at `t`; returns false when it had failed already
    /// or names no robot.
    pub fn fail(&mut self, n: RobotId, name: &str, t: f64) -> bool {
        match self.robots.get_mut(n.0) {
            Some(r) if r.alive => {
                r.alive = false;
                self.failures.push((name.to_string(), t));
                true
            }
            _ => false,
        }
    }

    /// (robot name, time) of each failure, in order.
    pub fn failures(&self) -> &[(String, f64)] {
        &self.failures
    }

    /// Every robot's positions per step, for the report.
    pub fn tracks(&self) -> Vec<Vec<Point2<f64>>> {
        self.robots.iter().map(|r| r.track.clone()).collect()
    }
}
