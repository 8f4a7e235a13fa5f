//! Per-body mocap tracking shared by the middleware bridges.
//!
//! A [`BodyTrack`] keeps the last scene-frame position of one tracked body, when it was seen
//! and a finite-difference velocity. Samples go through [`BodyTrack::update`]: a non-finite
//! sample is dropped, a sample older than the last one is rejected as out of order, and a
//! sample within `stale_after` seconds of the previous one updates the velocity; after a
//! longer gap the velocity is reset to zero. A body is fresh while its last sample is at most
//! `stale_after` seconds old ([`BodyTrack::is_fresh`]), and its position at a later time is
//! extrapolated with its velocity for at most `stale_after` seconds
//! ([`BodyTrack::position_at`]).
//!
//! [`Role`] and [`resolve_role`] / [`default_roles`] are the scene side of a body map: which
//! robot or target a body stands for.

use nalgebra::{Isometry3, Point2, Point3, Vector3};

use crate::scene::Scenario;

/// Slack on the freshness test, s.
const FRESH_SLACK: f64 = 1e-9;
/// A sample this much older than the last one is out of order, s.
const ORDER_SLACK: f64 = 1e-9;
/// The velocity is measured over at least this long, s: at 100 Hz a few milliseconds of
/// stamp jitter on consecutive samples would otherwise make it several times too large.
pub const VELOCITY_BASELINE: f64 = 0.05;

/// What [`BodyTrack::update`] did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackUpdate {
    /// The sample is now the body's last known position.
    Accepted,
    /// The sample is older than the last one; the track is unchanged.
    OutOfOrder,
    /// The sample has a non-finite coordinate; the track is unchanged.
    NonFinite,
    /// The sample is farther from the last one than the body's plausible top speed allows (a
    /// mocap swap or a teleport): it is the new position, and the velocity restarts at zero.
    Jumped,
}

/// A plausible top speed is this many times the fastest speed the scene gives a body.
pub const JUMP_SPEED_FACTOR: f64 = 3.0;

/// How far a body can plausibly move: faster motion between two samples is a jump (a mocap
/// swap or a teleport), not motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimit {
    /// Top speed, m/s.
    pub speed: f64,
    /// Distance allowed on top of `speed` × elapsed time (mocap noise, stamp jitter), m.
    pub tolerance: f64,
}

impl MotionLimit {
    /// No limit: every sample is motion.
    pub const NONE: MotionLimit = MotionLimit {
        speed: f64::INFINITY,
        tolerance: f64::INFINITY,
    };

    /// The limit of what `role` stands for in `scenario`: [`JUMP_SPEED_FACTOR`] times the
    /// fastest speed the scene allows it (a robot type's max speed; a target route's speed
    /// with its spread), with half a proximity threshold of tolerance. Static targets have
    /// no limit.
    pub fn for_role(scenario: &Scenario, role: Role) -> MotionLimit {
        let tolerance = 0.5 * scenario.params.proximity;
        let top = match role {
            Role::Robot(n) => scenario.robot_type(n).max_speed,
            Role::Target(m) => match scenario.targets[m].motion.speed_bounds() {
                None => return MotionLimit::NONE,
                Some((_, fastest)) => fastest,
            },
        };
        MotionLimit {
            speed: JUMP_SPEED_FACTOR * top,
            tolerance,
        }
    }

    /// Whether moving `distance` metres in `elapsed` seconds is a jump.
    pub fn is_jump(&self, distance: f64, elapsed: f64) -> bool {
        distance > self.speed * elapsed.max(0.0) + self.tolerance
    }
}

/// The track of one mocap body: last scene-frame position, when it was seen and its velocity.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BodyTrack {
    pos: Option<Point3<f64>>,
    vel: Vector3<f64>,
    seen: f64,
    /// The sample the velocity is measured from (time, scene-frame position).
    anchor: Option<(f64, Point3<f64>)>,
}

impl BodyTrack {
    /// A track with no sample yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes the mocap-frame sample `mocap` stamped `t` (mission time, s), brought to the scene
    /// frame with `mocap_to_scene`. The velocity is the finite difference to the previous sample
    /// when that is at most `stale_after` seconds older, and zero after a longer gap.
    pub fn update(
        &mut self,
        t: f64,
        mocap: Point3<f64>,
        mocap_to_scene: &Isometry3<f64>,
        stale_after: f64,
    ) -> TrackUpdate {
        self.update_limited(t, mocap, mocap_to_scene, stale_after, MotionLimit::NONE)
    }

    /// [`BodyTrack::update`] for a body that moves within `limit`: a sample farther from the
    /// previous one (in the scene's plane) than the limit allows is a jump
    /// ([`TrackUpdate::Jumped`]): taken as the new position with zero velocity, so that a
    /// teleport never becomes a velocity.
    pub fn update_limited(
        &mut self,
        t: f64,
        mocap: Point3<f64>,
        mocap_to_scene: &Isometry3<f64>,
        stale_after: f64,
        limit: MotionLimit,
    ) -> TrackUpdate {
        if !(mocap.x.is_finite() && mocap.y.is_finite() && mocap.z.is_finite()) {
            return TrackUpdate::NonFinite;
        }
        let p = mocap_to_scene * mocap;
        let mut outcome = TrackUpdate::Accepted;
        if let Some(prev) = self.pos {
            let dt = t - self.seen;
            if dt < -ORDER_SLACK {
                return TrackUpdate::OutOfOrder;
            }
            let planar = ((p.x - prev.x).powi(2) + (p.y - prev.y).powi(2)).sqrt();
            if limit.is_jump(planar, dt) {
                self.vel = Vector3::zeros();
                self.anchor = Some((t, p));
                outcome = TrackUpdate::Jumped;
            } else if dt > stale_after {
                self.vel = Vector3::zeros();
                self.anchor = Some((t, p));
            } else if let Some((ta, pa)) = self.anchor
                && t - ta >= VELOCITY_BASELINE - ORDER_SLACK
            {
                self.vel = (p - pa) / (t - ta);
                self.anchor = Some((t, p));
            }
        } else {
            self.anchor = Some((t, p));
        }
        self.pos = Some(p);
        self.seen = t;
        outcome
    }

    /// The last accepted scene-frame position, if any.
    pub fn position(&self) -> Option<Point3<f64>> {
        self.pos
    }

    /// The estimated scene-frame velocity (zero until two close samples were seen).
    pub fn velocity(&self) -> Vector3<f64> {
        self.vel
    }

    /// The last position and the velocity, if a sample was accepted.
    pub fn state(&self) -> Option<(Point3<f64>, Vector3<f64>)> {
        self.pos.map(|p| (p, self.vel))
    }

    /// Mission time of the last accepted sample, s, if any.
    pub fn last_seen(&self) -> Option<f64> {
        self.pos.map(|_| self.seen)
    }

    /// Seconds from the last accepted sample to `now` (negative if `now` is earlier), if any.
    pub fn age(&self, now: f64) -> Option<f64> {
        self.last_seen().map(|seen| now - seen)
    }

    /// Whether a sample was accepted at most `stale_after` seconds before `now`.
    pub fn is_fresh(&self, now: f64, stale_after: f64) -> bool {
        self.pos.is_some() && now - self.seen <= stale_after + FRESH_SLACK
    }

    /// The position at `now`, extrapolated with the velocity for at most `stale_after` seconds
    /// past the last sample (never backwards), whether or not the track is fresh.
    pub fn position_at(&self, now: f64, stale_after: f64) -> Option<Point3<f64>> {
        let p = self.pos?;
        let ahead = (now - self.seen).clamp(0.0, stale_after);
        Some(p + self.vel * ahead)
    }

    /// [`BodyTrack::position_at`] if the track is fresh at `now`, else `None`.
    pub fn fresh_position_at(&self, now: f64, stale_after: f64) -> Option<Point3<f64>> {
        if self.is_fresh(now, stale_after) {
            self.position_at(now, stale_after)
        } else {
            None
        }
    }
}

/// What a tracked body stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A robot, by scene index.
    Robot(usize),
    /// A target, by scene index.
    Target(usize),
}

/// Resolves a map entry naming exactly one of `robot` and `target` against `scenario`: the role
/// and the scene name. The error message says what is wrong (no such robot or target, or not
/// exactly one of them given); callers add where.
pub fn resolve_role(
    scenario: &Scenario,
    robot: Option<&str>,
    target: Option<&str>,
) -> Result<(Role, String), String> {
    match (robot, target) {
        (Some(r), None) => Ok((
            Role::Robot(
                scenario
                    .robot_index(r)
                    .ok_or_else(|| format!("scene `{}` has no robot `{r}`", scenario.name))?,
            ),
            r.to_string(),
        )),
        (None, Some(t)) => Ok((
            Role::Target(
                scenario
                    .target_index(t)
                    .ok_or_else(|| format!("scene `{}` has no target `{t}`", scenario.name))?,
            ),
            t.to_string(),
        )),
        _ => Err("needs exactly one of `robot` and `target`".into()),
    }
}

/// The bodies tracked without a map: every robot, then every moving target, in scene order,
/// each with its scene name.
pub fn default_roles(scenario: &Scenario) -> Vec<(Role, String)> {
    let robots = scenario
        .robots
        .iter()
        .enumerate()
        .map(|(n, r)| (Role::Robot(n), r.name.clone()));
    let targets = scenario
        .targets
        .iter()
        .enumerate()
        .filter(|(_, t)| !t.is_static())
        .map(|(m, t)| (Role::Target(m), t.name.clone()));
    robots.chain(targets).collect()
}

/// One (x, y) position per robot or target of a scene, `None` where unknown.
pub type Positions = Vec<Option<Point2<f64>>>;

/// Fresh (x, y) positions at `now` of every robot and every target of `scenario`, in scene
/// order, as [`Observation`](crate::online::Observation) wants them: `None` for a role without
/// a track (`track_of` gives the track standing for a role) or whose track is not fresh.
pub fn fresh_positions<'a>(
    scenario: &Scenario,
    track_of: impl Fn(Role) -> Option<&'a BodyTrack>,
    now: f64,
    stale_after: f64,
) -> (Positions, Positions) {
    let at = |role: Role| {
        track_of(role)
            .and_then(|t| t.fresh_position_at(now, stale_after))
            .map(|p| Point2::new(p.x, p.y))
    };
    let robots = (0..scenario.robots.len())
        .map(|n| at(Role::Robot(n)))
        .collect();
    let targets = (0..scenario.targets.len())
        .map(|m| at(Role::Target(m)))
        .collect();
    (robots, targets)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id() -> Isometry3<f64> {
        Isometry3::identity()
    }

    #[test]
    fn first_sample_is_accepted_with_zero_velocity() {
        let mut b = BodyTrack::new();
        assert_eq!(b.state(), None);
        assert_eq!(b.last_seen(), None);
        assert!(!b.is_fresh(0.0, 1.0));
        assert_eq!(
            b.update(2.0, Point3::new(1.0, 2.0, 3.0), &id(), 1.0),
            TrackUpdate::Accepted
        );
        assert_eq!(b.position(), Some(Point3::new(1.0, 2.0, 3.0)));
        assert_eq!(b.velocity(), Vector3::zeros());
        assert_eq!(b.last_seen(), Some(2.0));
        assert_eq!(b.age(2.5), Some(0.5));
    }

    #[test]
    fn velocity_is_the_finite_difference() {
        let mut b = BodyTrack::new();
        b.update(0.0, Point3::new(0.0, 0.0, 0.0), &id(), 1.0);
        b.update(0.5, Point3::new(1.0, 0.0, 0.0), &id(), 1.0);
        assert_eq!(b.velocity(), Vector3::new(2.0, 0.0, 0.0));
        // a repeated stamp keeps the velocity
        b.update(0.5, Point3::new(1.0, 0.0, 0.0), &id(), 1.0);
        assert_eq!(b.velocity(), Vector3::new(2.0, 0.0, 0.0));
    }

    #[test]
    fn a_jump_restarts_the_velocity_instead_of_becoming_one() {
        let limit = MotionLimit {
            speed: 2.0,
            tolerance: 0.1,
        };
        let mut b = BodyTrack::new();
        b.update_limited(0.0, Point3::new(0.0, 0.0, 0.0), &id(), 1.0, limit);
        let ok = b.update_limited(0.5, Point3::new(0.5, 0.0, 0.0), &id(), 1.0, limit);
        assert_eq!(
            (ok, b.velocity()),
            (TrackUpdate::Accepted, Vector3::new(1.0, 0.0, 0.0))
        );
        // 4 m in 0.5 s is 8 m/s > 2 m/s: a teleport.
        let jump = b.update_limited(1.0, Point3::new(4.5, 0.0, 0.0), &id(), 1.0, limit);
        assert_eq!(jump, TrackUpdate::Jumped);
        assert_eq!(b.velocity(), Vector3::zeros());
        assert_eq!(b.position(), Some(Point3::new(4.5, 0.0, 0.0)));
        assert_eq!(
            b.position_at(1.5, 1.0),
            b.position(),
            "no extrapolation of the jump"
        );
        // Within the tolerance, a sample at the same stamp is noise, not a jump.
        let noise = b.update_limited(1.0, Point3::new(4.55, 0.0, 0.0), &id(), 1.0, limit);
        assert_eq!(noise, TrackUpdate::Accepted);
        // Limits come from the scene: 3× the fastest speed, half the proximity of tolerance.
        let s = Scenario::load("lab").unwrap();
        let ut = MotionLimit::for_role(&s, Role::Robot(0));
        assert!((ut.speed - 0.75).abs() < 1e-12 && (ut.tolerance - 0.125).abs() < 1e-12);
        let a1 = MotionLimit::for_role(&s, Role::Target(0));
        assert!((a1.speed - 3.0 * 0.08 * 1.1).abs() < 1e-12, "{a1:?}");
        assert_eq!(
            MotionLimit::for_role(&s, Role::Target(2)),
            MotionLimit::NONE
        );
        assert!(!MotionLimit::NONE.is_jump(1e9, 0.0));
    }

    #[test]
    fn velocity_is_measured_over_a_baseline_so_stamp_jitter_stays_small() {
        // 1 m/s sampled at 100 Hz with ±4 ms of stamp jitter.
        let mut b = BodyTrack::new();
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            let truth = 0.01 * k as f64;
            let jitter = if k % 2 == 0 { 0.004 } else { -0.004 };
            b.update(truth + jitter, Point3::new(truth, 0.0, 0.0), &id(), 1.0);
            if k > 10 {
                worst = worst.max((b.velocity().x - 1.0).abs());
            }
        }
        // Consecutive samples alone would read 0.01 m / 2 ms = 5 m/s.
        assert!(worst < 0.2, "velocity error {worst}");
    }

    #[test]
    fn out_of_order_is_rejected() {
        let mut b = BodyTrack::new();
        b.update(1.0, Point3::new(1.0, 0.0, 0.0), &id(), 1.0);
        let before = b.clone();
        assert_eq!(
            b.update(0.5, Point3::new(9.0, 9.0, 9.0), &id(), 1.0),
            TrackUpdate::OutOfOrder
        );
        assert_eq!(b, before);
    }

    #[test]
    fn a_gap_resets_the_velocity() {
        let mut b = BodyTrack::new();
        b.update(0.0, Point3::new(0.0, 0.0, 0.0), &id(), 1.0);
        b.update(0.5, Point3::new(1.0, 0.0, 0.0), &id(), 1.0);
        assert_eq!(b.velocity(), Vector3::new(2.0, 0.0, 0.0));
        b.update(2.0, Point3::new(5.0, 0.0, 0.0), &id(), 1.0);
        assert_eq!(b.velocity(), Vector3::zeros());
        assert_eq!(b.position(), Some(Point3::new(5.0, 0.0, 0.0)));
    }

    #[test]
    fn extrapolation_is_clamped_to_stale_after() {
        let mut b = BodyTrack::new();
        b.update(0.0, Point3::new(0.0, 0.0, 0.0), &id(), 1.0);
        b.update(1.0, Point3::new(1.0, 0.0, 0.0), &id(), 1.0);
        let x = |now: f64| b.position_at(now, 1.0).unwrap().x;
        assert_eq!(x(1.5), 1.5);
        assert_eq!(x(5.0), 2.0); // at most stale_after ahead
        assert_eq!(x(0.5), 1.0); // never backwards
        assert!(b.is_fresh(2.0, 1.0));
        assert!(!b.is_fresh(2.1, 1.0));
        assert_eq!(b.fresh_position_at(2.1, 1.0), None);
        assert_eq!(b.fresh_position_at(1.5, 1.0).map(|p| p.x), Some(1.5));
    }

    #[test]
    fn non_finite_is_dropped() {
        let mut b = BodyTrack::new();
        for p in [
            Point3::new(f64::NAN, 0.0, 0.0),
            Point3::new(0.0, f64::INFINITY, 0.0),
            Point3::new(0.0, 0.0, f64::NEG_INFINITY),
        ] {
            assert_eq!(b.update(0.0, p, &id(), 1.0), TrackUpdate::NonFinite);
        }
        assert_eq!(b, BodyTrack::new());
    }

    #[test]
    fn samples_are_brought_to_the_scene_frame() {
        let shift = Isometry3::translation(10.0, 0.0, -1.0);
        let mut b = BodyTrack::new();
        b.update(0.0, Point3::new(1.0, 2.0, 3.0), &shift, 1.0);
        assert_eq!(b.position(), Some(Point3::new(11.0, 2.0, 2.0)));
    }

    #[test]
    fn roles_resolve_by_name() {
        let s = Scenario::load("lab").unwrap();
        assert_eq!(
            resolve_role(&s, Some("Ui2"), None),
            Ok((Role::Robot(3), "Ui2".to_string()))
        );
        assert_eq!(
            resolve_role(&s, None, Some("a1")),
            Ok((Role::Target(0), "a1".to_string()))
        );
        for (robot, target, want) in [
            (Some("X"), None, "scene `lab` has no robot `X`"),
            (None, Some("X"), "scene `lab` has no target `X`"),
            (
                Some("Ut1"),
                Some("a1"),
                "needs exactly one of `robot` and `target`",
            ),
            (None, None, "needs exactly one of `robot` and `target`"),
        ] {
            assert_eq!(resolve_role(&s, robot, target), Err(want.to_string()));
        }
        let mut track = BodyTrack::new();
        track.update(0.0, Point3::new(1.0, 2.0, 3.0), &id(), 1.0);
        let (robots, targets) =
            fresh_positions(&s, |r| (r == Role::Target(1)).then_some(&track), 0.5, 1.0);
        assert_eq!(robots, vec![None; s.robots.len()]);
        assert_eq!(targets[1], Some(Point2::new(1.0, 2.0)));
        assert_eq!(targets.iter().flatten().count(), 1);
        let (_, targets) = fresh_positions(&s, |_| Some(&track), 2.0, 1.0);
        assert!(targets.iter().all(Option::is_none));
        let roles = default_roles(&s);
        assert_eq!(roles.len(), 6);
        assert_eq!(roles[0].0, Role::Robot(0));
        assert_eq!(roles[4], (Role::Target(0), "a1".to_string()));
    }
}
