//! JSON encodings of the loop's observations, commands and events: one function per record,
//! used both by the recorder and by replay (which compares what it hears with what was
//! recorded, encoded the same way).

use nalgebra::Point2;
use serde_json::{Value, json};

use crate::online::{Command, Observation, RunEvent};
use crate::predict::Forecast;

/// Robot and target names, for readable records.
#[derive(Debug, Clone, Default)]
pub(crate) struct Names {
    pub robots: Vec<String>,
    pub targets: Vec<String>,
}

impl Names {
    pub(super) fn robot(&self, n: usize) -> String {
        self.robots
            .get(n)
            .cloned()
            .unwrap_or_else(|| format!("robot#{n}"))
    }

    pub(super) fn target(&self, m: usize) -> String {
        self.targets
            .get(m)
            .cloned()
            .unwrap_or_else(|| format!("target#{m}"))
    }
}

/// A number, with non-finite values as `null` (JSON has no ∞).
pub(crate) fn num(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn point(p: &Point2<f64>) -> Value {
    json!([p.x, p.y])
}

fn opt_point(p: &Option<Point2<f64>>) -> Value {
    p.as_ref().map_or(Value::Null, point)
}

/// Mission time in nanoseconds (MCAP log time); negative and non-finite times clamp to 0.
pub(crate) fn nanos(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// Foxglove `time`.
pub(crate) fn stamp(t: f64) -> Value {
    let ns = nanos(t);
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

pub(crate) fn observation(t: f64, step: usize, obs: &Observation) -> Value {
    json!({
        "time": t,
        "step": step,
        "robots": obs.robots.iter().map(opt_point).collect::<Vec<_>>(),
        "targets": obs.targets.iter().map(opt_point).collect::<Vec<_>>(),
        "events": obs.events,
        "failures": obs.failures,
        "submissions": obs.submissions.iter()
            .map(|(name, formula, priority)| json!({"name": name, "formula": formula, "priority": priority}))
            .collect::<Vec<_>>(),
        "cancellations": obs.cancellations,
    })
}

fn decode_point(v: &Value) -> Result<Option<Point2<f64>>, String> {
    match v {
        Value::Null => Ok(None),
        Value::Array(xy) if xy.len() == 2 => match (xy[0].as_f64(), xy[1].as_f64()) {
            (Some(x), Some(y)) => Ok(Some(Point2::new(x, y))),
            _ => Err(format!("bad point {v}")),
        },
        _ => Err(format!("bad point {v}")),
    }
}

fn field<'v>(v: &'v Value, key: &str) -> Result<&'v Value, String> {
    v.get(key).ok_or_else(|| format!("missing field `{key}`"))
}

fn f64_field(v: &Value, key: &str) -> Result<f64, String> {
    field(v, key)?
        .as_f64()
        .ok_or_else(|| format!("field `{key}` is not a number"))
}

fn array_field<'v>(v: &'v Value, key: &str) -> Result<&'v Vec<Value>, String> {
    field(v, key)?
        .as_array()
        .ok_or_else(|| format!("field `{key}` is not an array"))
}

/// Decodes an `umbrella.Observation` record into (time, observation).
pub(crate) fn decode_observation(v: &Value) -> Result<(f64, Observation), String> {
    let points = |key: &str| -> Result<Vec<Option<Point2<f64>>>, String> {
        array_field(v, key)?.iter().map(decode_point).collect()
    };
    let strings = |key: &str| -> Result<Vec<String>, String> {
        array_field(v, key)?
            .iter()
            .map(|s| {
                s.as_str()
                    .map(String::from)
                    .ok_or_else(|| format!("`{key}` holds a non-string"))
            })
            .collect()
    };
    let failures = array_field(v, "failures")?
        .iter()
        .map(|n| {
            n.as_u64()
                .map(|n| n as usize)
                .ok_or_else(|| "`failures` holds a non-index".to_string())
        })
        .collect::<Result<_, _>>()?;
    let submissions = array_field(v, "submissions")?
        .iter()
        .map(|s| {
            let text = |k: &str| {
                field(s, k)?
                    .as_str()
                    .map(String::from)
                    .ok_or_else(|| format!("submission `{k}` is not a string"))
            };
            Ok((text("name")?, text("formula")?, f64_field(s, "priority")?))
        })
        .collect::<Result<_, String>>()?;
    Ok((
        f64_field(v, "time")?,
        Observation {
            robots: points("robots")?,
            targets: points("targets")?,
            events: strings("events")?,
            failures,
            submissions,
            // Older recordings have no cancellations.
            cancellations: match v.get("cancellations") {
                Some(_) => strings("cancellations")?,
                None => Vec::new(),
            },
        },
    ))
}

pub(crate) fn dispatch(t: f64, commands: &[Command], names: &Names) -> Value {
    let commands: Vec<Value> = commands
        .iter()
        .enumerate()
        .map(|(n, c)| {
            let (kind, target, subtask, action) = match c {
                Command::Idle => ("idle", None, None, None),
                Command::GoTo { target, subtask } => ("goto", Some(*target), Some(*subtask), None),
                Command::Wait { target, subtask } => ("wait", Some(*target), Some(*subtask), None),
                Command::Perform {
                    target,
                    subtask,
                    action,
                } => (
                    "perform",
                    Some(*target),
                    Some(*subtask),
                    Some(action.as_str()),
                ),
            };
            json!({
                "robot": names.robot(n),
                "kind": kind,
                "target": target.map(|m| names.target(m)),
                "subtask": subtask,
                "action": action,
            })
        })
        .collect();
    json!({"time": t, "commands": commands})
}

fn plan_sequence(plan: &[(usize, Vec<(usize, String)>)], names: &Names) -> Value {
    plan.iter()
        .map(|(id, group)| {
            json!({
                "subtask": id,
                "robots": group.iter()
                    .map(|(n, a)| json!({"robot": names.robot(*n), "action": a}))
                    .collect::<Vec<_>>(),
            })
        })
        .collect()
}

/// The plan in force as per-robot sequences (`umbrella.Plan`).
pub(crate) fn plan_record(
    time: f64,
    reason: &str,
    adopted: bool,
    plan: &[(usize, Vec<(usize, String)>)],
    names: &Names,
) -> Value {
    let mut robots = serde_json::Map::new();
    for name in &names.robots {
        robots.insert(name.clone(), Value::Array(Vec::new()));
    }
    for (id, group) in plan {
        let members: Vec<String> = group.iter().map(|(n, _)| names.robot(*n)).collect();
        for (n, action) in group {
            if let Value::Array(steps) = robots
                .entry(names.robot(*n))
                .or_insert_with(|| Value::Array(Vec::new()))
            {
                steps.push(json!({"subtask": id, "action": action, "group": members}));
            }
        }
    }
    json!({"time": time, "reason": reason, "adopted": adopted, "robots": robots})
}

pub(crate) fn forecast(time: f64, forecasts: &[Forecast], names: &Names) -> Value {
    let targets: Vec<Value> = forecasts
        .iter()
        .enumerate()
        .map(|(m, f)| {
            json!({
                "target": names.target(m),
                "origin": point(&f.origin),
                "path": f.path.iter().map(point).collect::<Vec<_>>(),
                "radius": f.radius.iter().map(|r| num(*r)).collect::<Vec<_>>(),
                "max_speed": num(f.max_speed),
            })
        })
        .collect();
    json!({"time": time, "targets": targets})
}

/// The replan reason as recorded (kebab-case, as `ReplanReason` serialises).
pub(crate) fn reason_name(reason: crate::online::ReplanReason) -> String {
    serde_json::to_value(reason)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default()
}

/// The `umbrella.Event` record of an event, or `None` for forecasts (their own channel).
pub(crate) fn event(ev: &RunEvent<'_>, names: &Names) -> Option<Value> {
    let names_of = |robots: &[usize]| robots.iter().map(|n| names.robot(*n)).collect::<Vec<_>>();
    Some(match *ev {
        RunEvent::Released {
            time,
            task,
            formula,
        } => json!({"kind": "released", "time": time, "task": task, "formula": formula}),
        RunEvent::Rejected { time, task, error } => {
            json!({"kind": "rejected", "time": time, "task": task, "error": error})
        }
        RunEvent::Forecasts { .. } => return None,
        RunEvent::Replanned { event, plan } => json!({
            "kind": "replanned",
            "time": event.time,
            "reason": reason_name(event.reason),
            "adopted": event.adopted,
            "nodes": event.nodes,
            "eta_new": num(event.eta_new),
            "mean_new": num(event.mean_new),
            "eta_current": num(event.eta_current),
            "mean_current": num(event.mean_current),
            "pending": event.pending,
            "search_s": event.search_s,
            "plan": plan_sequence(plan, names),
        }),
        RunEvent::Started {
            time,
            subtask,
            proposition,
            robots,
        } => json!({"kind": "started", "time": time, "subtask": subtask,
            "proposition": proposition, "robots": names_of(robots)}),
        RunEvent::Completed {
            time,
            subtask,
            proposition,
            robots,
        } => json!({"kind": "completed", "time": time, "subtask": subtask,
            "proposition": proposition, "robots": names_of(robots)}),
        RunEvent::Failed { time, robot } => {
            json!({"kind": "failed", "time": time, "robot": names.robot(robot)})
        }
        RunEvent::Holding { time, reason } => {
            json!({"kind": "holding", "time": time, "reason": reason})
        }
        RunEvent::Resumed { time, held_for } => {
            json!({"kind": "resumed", "time": time, "held_for": held_for})
        }
        RunEvent::TargetAcquired { time, target } => {
            json!({"kind": "target-acquired", "time": time, "target": names.target(target)})
        }
        RunEvent::TargetAwaited {
            time,
            target,
            subtasks,
        } => json!({"kind": "target-awaited", "time": time, "target": names.target(target),
            "subtasks": subtasks}),
        RunEvent::TargetJumped {
            time,
            target,
            speed,
            limit,
        } => json!({"kind": "target-jumped", "time": time, "target": names.target(target),
            "speed": num(speed), "limit": num(limit)}),
    })
}

/// One line for the log channel.
pub(crate) fn log_line(ev: &RunEvent<'_>, names: &Names) -> Option<(u8, String)> {
    const INFO: u8 = 2;
    const WARNING: u8 = 3;
    Some(match *ev {
        RunEvent::Released {
            time,
            task,
            formula,
        } => (
            INFO,
            format!("t={time:.0}s released task {task}: {formula}"),
        ),
        RunEvent::Rejected { time, task, error } => (
            WARNING,
            format!("t={time:.0}s rejected task {task}: {error}"),
        ),
        RunEvent::Forecasts { .. } => return None,
        RunEvent::Replanned { event, plan } => (
            INFO,
            format!(
                "t={:.0}s replan ({}): {} nodes, η new {:.1} s vs current {:.1} s, {} pending → {} ({} steps in force)",
                event.time,
                reason_name(event.reason),
                event.nodes,
                event.eta_new,
                event.eta_current,
                event.pending,
                if event.adopted {
                    "adopted"
                } else {
                    "kept current plan"
                },
                plan.len()
            ),
        ),
        RunEvent::Started {
            time,
            proposition,
            robots,
            ..
        } => (
            INFO,
            format!(
                "t={time:.0}s started {proposition} with {}",
                robots
                    .iter()
                    .map(|n| names.robot(*n))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ),
        RunEvent::Completed {
            time, proposition, ..
        } => (INFO, format!("t={time:.0}s completed {proposition}")),
        RunEvent::Failed { time, robot } => (
            WARNING,
            format!("t={time:.0}s robot {} failed", names.robot(robot)),
        ),
        RunEvent::Holding { time, reason } => (
            WARNING,
            format!("t={time:.1}s planning failed, robots held, retrying every step: {reason}"),
        ),
        RunEvent::Resumed { time, held_for } => (
            INFO,
            format!("t={time:.1}s planning resumed after holding for {held_for:.1} s"),
        ),
        RunEvent::TargetAcquired { time, target } => (
            INFO,
            format!("t={time:.1}s target {} observed", names.target(target)),
        ),
        RunEvent::TargetAwaited {
            time,
            target,
            subtasks,
        } => (
            WARNING,
            format!(
                "t={time:.1}s target {} not observed yet: its {subtasks} subtask(s) wait",
                names.target(target)
            ),
        ),
        RunEvent::TargetJumped {
            time,
            target,
            speed,
            limit,
        } => (
            WARNING,
            format!(
                "t={time:.1}s target {} jumped ({speed:.2} m/s > plausible {limit:.2} m/s): \
                 its track restarts here",
                names.target(target)
            ),
        ),
    })
}
