//! The target book: per target, what the loop has seen of it (history, first and last
//! sightings, the track for plots, whether waiting on it was reported).

use nalgebra::Point2;

use super::TargetId;
use crate::scene::Scenario;

/// What the loop knows of one target.
#[derive(Debug, Clone, Default)]
pub struct TargetTrack {
    /// One position per step since its first real observation (or its last jump); empty while
    /// a moving target has not been seen.
    pub history: Vec<Point2<f64>>,
    /// The step of `history[0]`.
    pub origin: usize,
    /// The step and position of its last real observation.
    pub last_seen: Option<(usize, Point2<f64>)>,
    /// Whether waiting on it was reported.
    pub awaited: bool,
    /// Every known position per step, for the report's plots.
    pub track: Vec<Point2<f64>>,
}

/// What an observation changed about a moving target's track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sighting {
    /// Seen for the first time: its history starts.
    Acquired,
    /// Moved faster than plausible: its history restarts at the new position.
    Jumped {
        /// The implied speed, m/s.
        speed: f64,
        /// The plausible top speed, m/s.
        limit: f64,
    },
}

/// Every target's [`TargetTrack`].
#[derive(Debug, Clone, Default)]
pub struct TargetBook {
    targets: Vec<TargetTrack>,
}

impl TargetBook {
    /// An empty book for `count` targets.
    pub fn new(count: usize) -> Self {
        TargetBook {
            targets: vec![TargetTrack::default(); count],
        }
    }

    /// Number of targets.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether the book has no targets.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Target `m`'s track.
    pub fn get(&self, m: TargetId) -> &TargetTrack {
        &self.targets[m.0]
    }

    /// Target `m`'s history (one position per step since [`TargetTrack::origin`]).
    pub fn history(&self, m: TargetId) -> &[Point2<f64>] {
        &self.targets[m.0].history
    }

    /// Target `m`'s last known position, if any.
    pub fn position(&self, m: TargetId) -> Option<Point2<f64>> {
        self.targets[m.0].history.last().copied()
    }

    /// Marks that waiting on target `m` was reported; returns whether it was not before.
    pub fn mark_awaited(&mut self, m: TargetId) -> bool {
        !std::mem::replace(&mut self.targets[m.0].awaited, true)
    }

    /// Every target's positions per step, for the report.
    pub fn tracks(&self) -> Vec<Vec<Point2<f64>>> {
        self.targets.iter().map(|t| t.track.clone()).collect()
    }

    /// The true position of target `m` at step `k`, if its current history covers it.
    pub fn at_step(&self, m: TargetId, k: usize) -> Option<Point2<f64>> {
        let t = &self.targets[m.0];
        k.checked_sub(t.origin)
            .and_then(|i| t.history.get(i))
            .copied()
    }

    /// Takes target `m`'s observation at step `k` (`observed`: its fresh position, if any):
    /// a static target keeps the scene's position; a stale moving target repeats its last
    /// position (filled in by interpolation once it is seen again); a first sighting or a
    /// jump restarts its history. Returns what changed.
    pub fn observe(
        &mut self,
        scenario: &Scenario,
        m: TargetId,
        k: usize,
        observed: Option<Point2<f64>>,
    ) -> Option<Sighting> {
        let dt = scenario.params.dt;
        let target = &scenario.targets[m.0];
        let book = &mut self.targets[m.0];
        if target.is_static() {
            // A static target's position is the scene's: known, not invented.
            let p = observed
                .or_else(|| book.history.last().copied())
                .unwrap_or_else(|| target.motion.start());
            if book.history.is_empty() {
                book.origin = k;
            }
            book.history.push(p);
            book.track.push(p);
            return None;
        }
        let sighting = match (observed, book.last_seen) {
            (None, _) => {
                // Stale: hold the last known position (nothing while never seen).
                if let Some(&last) = book.history.last() {
                    book.history.push(last);
                    book.track.push(last);
                }
                None
            }
            (Some(p), None) => {
                book.restart(k, p);
                Some(Sighting::Acquired)
            }
            (Some(p), Some((k0, p0))) => {
                let gap = k.saturating_sub(k0).max(1);
                let elapsed = gap as f64 * dt;
                let distance = (p - p0).norm();
                let limit = crate::tracking::MotionLimit::for_role(
                    scenario,
                    crate::tracking::Role::Target(m.0),
                );
                if limit.is_jump(distance, elapsed) {
                    book.restart(k, p);
                    Some(Sighting::Jumped {
                        speed: distance / elapsed,
                        limit: limit.speed,
                    })
                } else {
                    // Steps k0+1 … k−1 repeated p0 while stale: interpolate them.
                    let origin = book.origin;
                    for j in 1..gap {
                        let at = p0 + (p - p0) * (j as f64 / gap as f64);
                        if let Some(h) = book.history.get_mut(k0 + j - origin) {
                            *h = at;
                        }
                    }
                    book.history.push(p);
                    book.track.push(p);
                    None
                }
            }
        };
        if observed.is_some() {
            book.last_seen = observed.map(|p| (k, p));
        }
        sighting
    }
}

impl TargetTrack {
    /// Starts the history afresh at step `k` with position `p` (first sighting or a jump).
    fn restart(&mut self, k: usize, p: Point2<f64>) {
        self.history = vec![p];
        self.origin = k;
        self.track.push(p);
    }
}
