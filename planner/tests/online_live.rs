//! The online loop on live-like input: bodies seen late or at unexpected places, targets that
//! jump, robots whose poses arrive after the start, and observations that do not fit the
//! scene. A scripted world stands in for mocap: targets are where the script says (or not
//! observed), robots fly straight at their commanded target (the lab scene is all UAVs).

use gpu_rollouts::CpuBackend;
use nalgebra::Point2;
use planner::online::{
    Command, Link, LinkError, Observation, OnlineError, OnlinePlanner, PlanningFailure, RunEvent,
    RunOptions, RunReport,
};
use planner::scene::Scenario;

type Script = Box<dyn Fn(usize, f64) -> Option<Point2<f64>>>;

/// A kinematic world with scripted target observations.
struct ScriptedWorld {
    scenario: Scenario,
    robots: Vec<Point2<f64>>,
    commands: Vec<Command>,
    last: f64,
    /// Where target `m` is observed at time `t` (None: not observed).
    target: Script,
    /// Robot `n`'s pose is observed from this time on.
    robot_visible_from: Vec<f64>,
    /// What the loop reported, as (kind, time, detail).
    events: Vec<(String, f64, String)>,
    /// Commands per step, for checks of what robots were told while held.
    dispatched: Vec<(f64, Vec<Command>)>,
}

impl ScriptedWorld {
    fn new(scenario: &Scenario, target: Script) -> ScriptedWorld {
        let n = scenario.robots.len();
        ScriptedWorld {
            robots: scenario.robots.iter().map(|r| r.initial).collect(),
            commands: vec![Command::Idle; n],
            last: 0.0,
            target,
            robot_visible_from: vec![0.0; n],
            events: Vec::new(),
            dispatched: Vec::new(),
            scenario: scenario.clone(),
        }
    }

    fn kinds(&self, kind: &str) -> Vec<&(String, f64, String)> {
        self.events.iter().filter(|e| e.0 == kind).collect()
    }

    fn truth(&self, m: usize, t: f64) -> Point2<f64> {
        let fixed = self.scenario.targets[m].motion.start();
        if self.scenario.targets[m].is_static() {
            return fixed;
        }
        (self.target)(m, t).unwrap_or(fixed)
    }
}

impl Link for ScriptedWorld {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.commands = commands.to_vec();
        self.dispatched.push((time, commands.to_vec()));
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        let dt = time - self.last;
        self.last = time;
        for n in 0..self.robots.len() {
            if let Some(m) = self.commands[n].target() {
                let goal = self.truth(m, time);
                let step = self.scenario.robot_type(n).max_speed * dt;
                let d = goal - self.robots[n];
                self.robots[n] = if d.norm() <= step {
                    goal
                } else {
                    self.robots[n] + d * (step / d.norm())
                };
            }
        }
        Ok(Observation {
            robots: (0..self.robots.len())
                .map(|n| (time >= self.robot_visible_from[n]).then_some(self.robots[n]))
                .collect(),
            targets: (0..self.scenario.targets.len())
                .map(|m| {
                    if self.scenario.targets[m].is_static() {
                        Some(self.scenario.targets[m].motion.start())
                    } else {
                        (self.target)(m, time)
                    }
                })
                .collect(),
            ..Default::default()
        })
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        let name = |m: usize| self.scenario.targets[m].name.clone();
        let e = match *event {
            RunEvent::Holding { time, reason } => ("holding", time, reason.to_string()),
            RunEvent::Resumed { time, held_for } => ("resumed", time, held_for.to_string()),
            RunEvent::TargetAwaited { time, target, .. } => ("awaited", time, name(target)),
            RunEvent::TargetAcquired { time, target } => ("acquired", time, name(target)),
            RunEvent::TargetJumped { time, target, .. } => ("jumped", time, name(target)),
            RunEvent::Started {
                time, proposition, ..
            } => ("started", time, proposition.to_string()),
            _ => return,
        };
        self.events.push((e.0.to_string(), e.1, e.2));
    }
}

fn options(s: &Scenario, on_failure: PlanningFailure) -> RunOptions {
    let mut opts = RunOptions::for_scenario(s);
    opts.mcts.max_iterations = Some(30);
    opts.calibration_size = 100;
    opts.max_time = 200.0;
    opts.on_planning_failure = on_failure;
    opts
}

fn run(
    s: &Scenario,
    world: &mut ScriptedWorld,
    on_failure: PlanningFailure,
) -> Result<RunReport, OnlineError> {
    let mut planner = OnlinePlanner::new(s, &CpuBackend, options(s, on_failure))?;
    planner.run(world, &mut |_| {})
}

fn lab() -> Scenario {
    Scenario::load("lab").expect("lab scene")
}

/// Target `m`'s parked position far from its nominal start (both UGVs stand still).
fn parked(s: &Scenario, m: usize) -> Point2<f64> {
    let start = s.targets[m].motion.start();
    Point2::new(4.95 - start.x, 4.95 - start.y)
}

#[test]
fn targets_first_seen_far_from_their_nominal_start_are_planned_from_where_they_are() {
    // The UGVs stand still at mirrored positions (metres from their nominal starts) and a1 is
    // not seen before t = 10 s. Inventing the nominal start until the first pose made that
    // pose a jump of several m/s, and planning infeasible.
    let s = lab();
    let a1 = s.target_index("a1").unwrap();
    let spots: Vec<Point2<f64>> = (0..s.targets.len()).map(|m| parked(&s, m)).collect();
    let mut world = ScriptedWorld::new(
        &s,
        Box::new(move |m, t| (m != a1 || t >= 10.0).then_some(spots[m])),
    );
    let report = run(&s, &mut world, PlanningFailure::Stop).expect("plans without a jump");
    assert!(report.trace_accepted, "{report:#?}");
    assert_eq!(report.subtasks_completed, report.subtasks_total);
    let awaited = world.kinds("awaited");
    assert_eq!(awaited.len(), 1, "{:?}", world.events);
    assert_eq!((awaited[0].1, awaited[0].2.as_str()), (0.0, "a1"));
    let acquired: Vec<_> = world.kinds("acquired");
    let a1_seen = acquired.iter().find(|e| e.2 == "a1").expect("a1 acquired");
    assert_eq!(a1_seen.1, 10.0);
    assert!(world.kinds("jumped").is_empty(), "{:?}", world.events);
    // Nothing on a1 starts before it was seen; the robots meet it where it really is.
    let track = world
        .kinds("started")
        .into_iter()
        .find(|e| e.2 == "track_a1")
        .expect("track_a1 started")
        .1;
    assert!(track >= 10.0, "track_a1 started at {track}");
    for e in &report.executed {
        if e.proposition.ends_with("_a1") {
            assert!(e.start >= 10.0, "{e:?}");
        }
    }
}

#[test]
fn a_teleported_target_restarts_its_track_instead_of_becoming_fast() {
    // a2 drives slowly, then the mocap swaps it 3 m away at t = 20 s.
    let s = lab();
    let a2 = s.target_index("a2").unwrap();
    let start = s.targets[a2].motion.start();
    let mut world = ScriptedWorld::new(
        &s,
        Box::new(move |m, t| {
            let base = if m == a2 {
                start
            } else {
                Point2::new(1.2, 2.0)
            };
            let drift = Point2::new(base.x, base.y - (0.02 * t).min(0.5));
            Some(if m == a2 && t >= 20.0 {
                Point2::new(drift.x - 2.5, drift.y + 1.5)
            } else {
                drift
            })
        }),
    );
    let report = run(&s, &mut world, PlanningFailure::Stop).expect("a jump is not infeasible");
    assert!(report.trace_accepted);
    let jumped = world.kinds("jumped");
    assert_eq!(jumped.len(), 1, "{:?}", world.events);
    assert_eq!((jumped[0].1, jumped[0].2.as_str()), (20.0, "a2"));
}

#[test]
fn planning_failures_hold_the_robots_and_planning_resumes() {
    // The trackers' poses arrive only at t = 15 s: until then no live team can track, which
    // is infeasible. A live loop holds and retries; the simulated-run policy stops.
    let s = lab();
    let spots: Vec<Point2<f64>> = (0..s.targets.len())
        .map(|m| s.targets[m].motion.start())
        .collect();
    let script = move |spots: Vec<Point2<f64>>| -> Script { Box::new(move |m, _| Some(spots[m])) };
    let trackers: Vec<usize> = ["Ut1", "Ut2"]
        .iter()
        .map(|r| s.robot_index(r).unwrap())
        .collect();

    let mut stopped = ScriptedWorld::new(&s, script(spots.clone()));
    for &n in &trackers {
        stopped.robot_visible_from[n] = 15.0;
    }
    let e = run(&s, &mut stopped, PlanningFailure::Stop)
        .unwrap_err()
        .to_string();
    assert!(e.contains("infeasible") && e.contains("track"), "{e}");

    let mut held = ScriptedWorld::new(&s, script(spots));
    for &n in &trackers {
        held.robot_visible_from[n] = 15.0;
    }
    let report = run(&s, &mut held, PlanningFailure::Hold).expect("a live run never stops");
    assert!(report.trace_accepted, "{report:#?}");
    assert_eq!(report.subtasks_completed, report.subtasks_total);
    let holding = held.kinds("holding");
    assert_eq!(
        holding.len(),
        1,
        "reported once, not every step: {holding:?}"
    );
    assert_eq!(holding[0].1, 0.0);
    assert!(
        holding[0].2.contains("Ut1") && holding[0].2.contains("not observed"),
        "the reason names the missing robots: {}",
        holding[0].2
    );
    let resumed = held.kinds("resumed");
    assert_eq!(resumed.len(), 1);
    assert_eq!((resumed[0].1, resumed[0].2.as_str()), (15.0, "15"));
    // The report lists the hold: from 0 s, for 15 s, and why.
    assert_eq!(report.held.len(), 1, "{:?}", report.held);
    assert_eq!((report.held[0].from, report.held[0].seconds), (0.0, 15.0));
    assert!(
        report.held[0].reason.contains("not observed"),
        "{:?}",
        report.held
    );
    // While held, nobody was sent anywhere.
    for (t, commands) in held.dispatched.iter().filter(|(t, _)| *t < 15.0) {
        assert!(
            commands.iter().all(|c| *c == Command::Idle),
            "t = {t}: {commands:?}"
        );
    }
    assert!(held.kinds("started").iter().all(|e| e.1 >= 15.0));
}

/// A link that returns `bad` at t = 1 s and well-formed observations otherwise.
struct Malformed {
    good: Observation,
    bad: Observation,
    time: f64,
}

impl Link for Malformed {
    fn dispatch(&mut self, _time: f64, _commands: &[Command]) -> Result<(), LinkError> {
        Ok(())
    }
    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.time = time;
        Ok(if time >= 1.0 {
            self.bad.clone()
        } else {
            self.good.clone()
        })
    }
}

#[test]
fn observations_that_do_not_fit_the_scene_are_refused_with_what_and_when() {
    let s = lab();
    let good = Observation {
        robots: s.robots.iter().map(|r| Some(r.initial)).collect(),
        targets: s.targets.iter().map(|t| Some(t.motion.start())).collect(),
        ..Default::default()
    };
    let mut short = good.clone();
    short.targets.pop();
    let mut nan = good.clone();
    nan.robots[1] = Some(Point2::new(f64::NAN, 0.0));
    let mut failure = good.clone();
    failure.failures = vec![17];
    for (bad, want) in [
        (short, "has 4 target slots, but scene `lab` has 5 targets"),
        (nan, "robot `Ut2` has a non-finite position"),
        (failure, "robot failure 17 names no robot"),
    ] {
        let mut link = Malformed {
            good: good.clone(),
            bad,
            time: 0.0,
        };
        let mut planner =
            OnlinePlanner::new(&s, &CpuBackend, options(&s, PlanningFailure::Hold)).unwrap();
        let e = planner.run(&mut link, &mut |_| {}).unwrap_err();
        assert!(
            matches!(e, OnlineError::Observation(_)),
            "a malformed observation is an observation error: {e:?}"
        );
        let e = e.to_string();
        assert!(e.contains(want) && e.contains("t = 1 s"), "{e}");
        assert_eq!(link.time, 1.0, "refused at the step it arrived");
    }
}

#[test]
fn a_scene_built_in_code_with_more_robots_than_the_planner_holds_is_refused_not_a_panic() {
    // Scene files are checked when they load; a scenario built in code reaches the planner.
    let mut s = lab();
    let template = s.robots[0].clone();
    while s.robots.len() <= gpu_rollouts::MAX_ROBOTS {
        let mut r = template.clone();
        r.name = format!("X{}", s.robots.len());
        s.robots.push(r);
    }
    let starts: Vec<Point2<f64>> = s.targets.iter().map(|t| t.motion.start()).collect();
    let mut world = ScriptedWorld::new(&s, Box::new(move |m, _| Some(starts[m])));
    let e = run(&s, &mut world, PlanningFailure::Stop)
        .unwrap_err()
        .to_string();
    let limit = gpu_rollouts::MAX_ROBOTS;
    assert!(
        e.contains(&format!(
            "robots: {} exceeds the limit of {limit}",
            limit + 1
        )),
        "{e}"
    );
}
