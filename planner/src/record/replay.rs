//! Replay: a [`Link`] that feeds a recording's observations back to the online loop step by
//! step and compares every decision the loop reports (forecasts, releases, replans with their
//! η values, nodes and plans, starts, completions, failures, dispatches) with the recorded one.

use std::collections::VecDeque;

use serde_json::Value;

use super::encode::{self, Names};
use super::reader::Recording;
use crate::online::{Command, Link, LinkError, Observation, RunEvent};

/// How many divergences a replay keeps in detail (the count goes on).
const KEEP: usize = 20;

/// One place where the replayed run differs from the recorded one.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Divergence {
    /// Mission time of the record, s.
    pub time: f64,
    /// Which stream (`event`, `dispatch`, `forecast`, `observation`).
    pub stream: String,
    /// What the recording holds (JSON, or `(none)`).
    pub recorded: String,
    /// What the replay produced (JSON, or `(none)`).
    pub replayed: String,
    /// The top-level fields that differ, when both are records.
    pub fields: Vec<String>,
}

/// What a replay compared and found.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReplayOutcome {
    /// Observations fed to the loop.
    pub steps: usize,
    /// Event records compared.
    pub events: usize,
    /// Of which replans.
    pub replans: usize,
    /// Dispatch records compared.
    pub dispatches: usize,
    /// Forecast records compared.
    pub forecasts: usize,
    /// Total divergences found.
    pub divergence_count: usize,
    /// The first divergences, in order.
    pub divergences: Vec<Divergence>,
}

impl ReplayOutcome {
    /// Whether the replay reproduced every recorded decision.
    pub fn identical(&self) -> bool {
        self.divergence_count == 0
    }
}

/// Feeds recorded observations and checks the loop's decisions against the recording.
pub struct ReplayLink {
    names: Names,
    observations: VecDeque<(f64, Observation)>,
    dispatches: VecDeque<Value>,
    events: VecDeque<Value>,
    forecasts: VecDeque<Value>,
    outcome: ReplayOutcome,
}

/// A record without its wall-clock fields (search time), which no replay reproduces.
fn comparable(mut v: Value) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.remove("search_s");
    }
    v
}

/// JSON through text and back, so fresh values compare like recorded ones.
fn normalised(v: &Value) -> Value {
    serde_json::from_str(&v.to_string()).unwrap_or(Value::Null)
}

impl ReplayLink {
    /// A replay of `recording` (robot and target names from its metadata).
    pub fn new(recording: &Recording) -> ReplayLink {
        let list = |key: &str| -> Vec<String> {
            recording
                .metadata
                .get(key)
                .and_then(|s| serde_json::from_str(s).ok())
                .unwrap_or_default()
        };
        ReplayLink {
            names: Names {
                robots: list(super::meta::ROBOTS),
                targets: list(super::meta::TARGETS),
            },
            observations: recording.observations.iter().cloned().collect(),
            dispatches: recording.dispatches.iter().cloned().collect(),
            events: recording.events.iter().cloned().collect(),
            forecasts: recording.forecasts.iter().cloned().collect(),
            outcome: ReplayOutcome::default(),
        }
    }

    fn diverge(
        &mut self,
        time: f64,
        stream: &str,
        recorded: Option<&Value>,
        replayed: Option<&Value>,
    ) {
        self.outcome.divergence_count += 1;
        if self.outcome.divergences.len() < KEEP {
            let show = |v: Option<&Value>| v.map_or_else(|| "(none)".to_string(), Value::to_string);
            let fields = match (recorded, replayed) {
                (Some(Value::Object(a)), Some(Value::Object(b))) => {
                    let keys: std::collections::BTreeSet<&String> = a
                        .keys()
                        .chain(b.keys())
                        .filter(|k| a.get(*k) != b.get(*k))
                        .collect();
                    keys.into_iter().cloned().collect()
                }
                _ => Vec::new(),
            };
            self.outcome.divergences.push(Divergence {
                time,
                stream: stream.to_string(),
                recorded: show(recorded),
                replayed: show(replayed),
                fields,
            });
        }
    }

    fn compare(&mut self, stream: &str, time: f64, fresh: Value) {
        let queue = match stream {
            "event" => &mut self.events,
            "dispatch" => &mut self.dispatches,
            _ => &mut self.forecasts,
        };
        let recorded = queue.pop_front().map(comparable);
        let fresh = comparable(normalised(&fresh));
        if recorded.as_ref() != Some(&fresh) {
            self.diverge(time, stream, recorded.as_ref(), Some(&fresh));
        }
    }

    /// Ends the replay: records the replay never reached count as divergences.
    pub fn finish(mut self) -> ReplayOutcome {
        let leftovers: Vec<(&str, Value)> = self
            .events
            .drain(..)
            .map(|v| ("event", v))
            .chain(self.dispatches.drain(..).map(|v| ("dispatch", v)))
            .chain(self.forecasts.drain(..).map(|v| ("forecast", v)))
            .collect();
        for (stream, v) in leftovers {
            let t = v["time"].as_f64().unwrap_or(f64::NAN);
            self.diverge(t, stream, Some(&v), None);
        }
        if let Some((t, _)) = self.observations.front().cloned() {
            let left = self.observations.len();
            self.diverge(
                t,
                "observation",
                Some(&Value::String(format!(
                    "{left} more recorded steps from t = {t} s"
                ))),
                Some(&Value::String("the replayed run stopped".into())),
            );
        }
        self.outcome
    }

    /// What has been compared so far.
    pub fn outcome(&self) -> &ReplayOutcome {
        &self.outcome
    }
}

impl Link for ReplayLink {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.outcome.dispatches += 1;
        let fresh = encode::dispatch(time, commands, &self.names);
        self.compare("dispatch", time, fresh);
        Ok(())
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        let Some((t, obs)) = self.observations.pop_front() else {
            return Err(LinkError::RecordingEnded {
                time,
                steps: self.outcome.steps,
            });
        };
        if (t - time).abs() > 1e-9 {
            let (rec, rep) = (Value::from(t), Value::from(time));
            self.diverge(time, "observation", Some(&rec), Some(&rep));
        }
        self.outcome.steps += 1;
        Ok(obs)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        match *event {
            RunEvent::Forecasts { time, forecasts } => {
                self.outcome.forecasts += 1;
                let fresh = encode::forecast(time, forecasts, &self.names);
                self.compare("forecast", time, fresh);
            }
            ref ev => {
                if let Some(fresh) = encode::event(ev, &self.names) {
                    self.outcome.events += 1;
                    if matches!(ev, RunEvent::Replanned { .. }) {
                        self.outcome.replans += 1;
                    }
                    let t = fresh["time"].as_f64().unwrap_or(f64::NAN);
                    self.compare("event", t, fresh);
                }
            }
        }
    }
}
