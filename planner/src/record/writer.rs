//! The streaming MCAP writer and the recording link decorator.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use nalgebra::Point2;
use serde_json::{Value, json};

use super::encode::{self, Names, stamp};
use super::{CHUNK_SIZE, FLUSH_INTERVAL, FORMAT, METADATA_NAME, RecordError, meta, schema, topics};
use crate::online::{Command, Link, LinkError, Observation, RunEvent, RunReport};
use crate::predict::Forecast;
use crate::scene::{Mobility, Scenario};

/// How many messages each topic got, and where the file is.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RecordStats {
    /// The file.
    pub path: String,
    /// Messages per topic (every topic listed, zero counts included).
    pub messages: BTreeMap<String, u64>,
    /// Total messages.
    pub total: u64,
}

struct Look {
    names: Names,
    robot_ground: Vec<bool>,
    robot_type: Vec<usize>,
    target_static: Vec<bool>,
    target_appears: Vec<f64>,
    robot_last: Vec<Point2<f64>>,
    target_last: Vec<Point2<f64>>,
    failed: Vec<bool>,
}

/// A second destination for everything a [`Recorder`] writes (a live viewer): the same
/// channels, JSON schemas and JSON messages as `run.mcap`.
pub trait LiveSink: Send {
    /// The recording's channels: `(topic, schema name, JSON schema)`.
    fn channels(&mut self, channels: &[(&'static str, &'static str, String)]);
    /// One message on `topic`, stamped `log_time` (ns of mission time).
    fn message(&mut self, topic: &'static str, log_time: u64, data: &[u8]);
}

/// How often the static scene map is sent again to a live sink (viewers that join late get it).
const LIVE_MAP_PERIOD: Duration = Duration::from_secs(2);

/// Streams a run into an MCAP file. Use it through [`RecordingLink`], or call its methods
/// directly from a loop of your own.
pub struct Recorder<W: Write + Seek> {
    mcap: Option<Writer<W>>,
    /// A live viewer fed the same messages, if any.
    live: Option<Box<dyn LiveSink>>,
    /// `(topic, schema name, JSON schema)` of every channel.
    schemas: Vec<(&'static str, &'static str, String)>,
    /// The static map message, re-sent to the live sink every [`LIVE_MAP_PERIOD`].
    map_message: Option<(u64, Vec<u8>)>,
    last_map_sent: Instant,
    path: String,
    channels: BTreeMap<&'static str, u16>,
    counts: BTreeMap<&'static str, u64>,
    look: Look,
    step: usize,
    sequence: u32,
    last_flush: Instant,
}

const TYPE_COLOURS: [[f64; 3]; 6] = [
    [0.12, 0.47, 0.71],
    [1.0, 0.5, 0.05],
    [0.17, 0.63, 0.17],
    [0.84, 0.15, 0.16],
    [0.58, 0.4, 0.74],
    [0.55, 0.34, 0.29],
];
const TARGET_COLOURS: [[f64; 3]; 6] = [
    [0.89, 0.1, 0.11],
    [0.6, 0.31, 0.64],
    [1.0, 0.5, 0.0],
    [0.65, 0.34, 0.16],
    [0.97, 0.51, 0.75],
    [0.3, 0.69, 0.29],
];

fn rgba(c: [f64; 3], a: f64) -> Value {
    json!({"r": c[0], "g": c[1], "b": c[2], "a": a})
}

fn pose_at(x: f64, y: f64, z: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

fn entity(t: f64, id: &str) -> Value {
    json!({
        "timestamp": stamp(t), "frame_id": "scene", "id": id,
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
        "triangles": [], "texts": [], "models": [],
    })
}

fn push(e: &mut Value, key: &str, v: Value) {
    if let Some(a) = e[key].as_array_mut() {
        a.push(v);
    }
}

fn line(kind: u32, points: &[Point2<f64>], z: f64, thickness: f64, colour: Value) -> Value {
    json!({
        "type": kind, "pose": pose_at(0.0, 0.0, 0.0), "thickness": thickness,
        "scale_invariant": false,
        "points": points.iter().map(|p| json!({"x": p.x, "y": p.y, "z": z})).collect::<Vec<_>>(),
        "color": colour, "colors": [], "indices": [],
    })
}

fn text(p: Point2<f64>, z: f64, s: &str, size: f64) -> Value {
    json!({"pose": pose_at(p.x, p.y, z), "billboard": true, "font_size": size,
        "scale_invariant": true, "color": rgba([0.1, 0.1, 0.1], 1.0), "text": s})
}

fn disc(p: Point2<f64>, radius: f64, z: f64, colour: Value) -> Value {
    json!({"pose": pose_at(p.x, p.y, z), "size": {"x": 2.0 * radius, "y": 2.0 * radius, "z": 0.5},
        "bottom_scale": 1.0, "top_scale": 1.0, "color": colour})
}

fn poses(t: f64, points: &[Point2<f64>], z: &[f64]) -> Value {
    json!({
        "timestamp": stamp(t),
        "frame_id": "scene",
        "poses": points.iter().zip(z).map(|(p, z)| pose_at(p.x, p.y, *z)).collect::<Vec<_>>(),
    })
}

impl Recorder<BufWriter<File>> {
    /// Creates (truncates) `path` and starts a recording of `scenario` with the run's
    /// `metadata` (keys in [`meta`]; format, scene, robot and target names are added).
    pub fn create(
        path: &Path,
        scenario: &Scenario,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Recorder::new(
            BufWriter::new(file),
            &path.display().to_string(),
            scenario,
            metadata,
        )
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// Starts a recording into `w`; `path` names it in errors.
    pub fn new(
        w: W,
        path: &str,
        scenario: &Scenario,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        let werr = |source| RecordError::Write {
            path: path.to_string(),
            source,
        };
        let mut mcap = WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_SIZE))
            .library(concat!("umbrella-rs planner ", env!("CARGO_PKG_VERSION")))
            .create(w)
            .map_err(werr)?;
        let names = Names {
            robots: scenario.robots.iter().map(|r| r.name.clone()).collect(),
            targets: scenario.targets.iter().map(|t| t.name.clone()).collect(),
        };
        let mut all = metadata.clone();
        all.insert(meta::FORMAT.into(), FORMAT.into());
        all.entry(meta::SCENE.into())
            .or_insert_with(|| scenario.name.clone());
        all.entry(meta::SEED.into())
            .or_insert_with(|| scenario.params.seed.to_string());
        all.insert(meta::ROBOTS.into(), json!(names.robots).to_string());
        all.insert(meta::TARGETS.into(), json!(names.targets).to_string());
        mcap.write_metadata(&Metadata {
            name: METADATA_NAME.into(),
            metadata: all,
        })
        .map_err(werr)?;
        let mut channels = BTreeMap::new();
        let mut schemas = Vec::new();
        for (topic, schema_name) in topics::ALL {
            let schema = match schema_name {
                "foxglove.SceneUpdate" => schema::scene_update(),
                "foxglove.PosesInFrame" => schema::poses_in_frame(),
                "foxglove.Log" => schema::log(),
                "umbrella.Observation" => schema::observation(),
                "umbrella.Dispatch" => schema::dispatch(),
                "umbrella.Event" => schema::event(),
                "umbrella.Plan" => schema::plan(),
                "umbrella.Forecast" => schema::forecast(),
                _ => schema::run_report(),
            };
            let schema = schema.to_string();
            let sid = mcap
                .add_schema(schema_name, "jsonschema", schema.as_bytes())
                .map_err(werr)?;
            schemas.push((topic, schema_name, schema));
            let cid = mcap
                .add_channel(sid, topic, "json", &BTreeMap::new())
                .map_err(werr)?;
            channels.insert(topic, cid);
        }
        let look = Look {
            robot_ground: (0..scenario.robots.len())
                .map(|n| scenario.robot_type(n).mobility == Mobility::Ground)
                .collect(),
            robot_type: scenario.robots.iter().map(|r| r.robot_type).collect(),
            target_static: scenario.targets.iter().map(|t| t.is_static()).collect(),
            target_appears: scenario.targets.iter().map(|t| t.appears_at).collect(),
            robot_last: scenario.robots.iter().map(|r| r.initial).collect(),
            target_last: scenario.targets.iter().map(|t| t.motion.start()).collect(),
            failed: vec![false; scenario.robots.len()],
            names,
        };
        let mut rec = Recorder {
            mcap: Some(mcap),
            live: None,
            schemas,
            map_message: None,
            last_map_sent: Instant::now(),
            path: path.to_string(),
            counts: channels.keys().map(|t| (*t, 0)).collect(),
            channels,
            look,
            step: 0,
            sequence: 0,
            last_flush: Instant::now(),
        };
        rec.map(scenario)?;
        rec.log(
            0.0,
            2,
            &format!(
                "recording {} (seed {})",
                scenario.name, scenario.params.seed
            ),
        )?;
        Ok(rec)
    }

    fn put(&mut self, topic: &'static str, t: f64, value: &Value) -> Result<(), RecordError> {
        let path = &self.path;
        let mcap = self.mcap.as_mut().ok_or_else(|| RecordError::Content {
            path: path.clone(),
            why: "the recording is already finished".into(),
        })?;
        let channel_id = self.channels[topic];
        let data = serde_json::to_vec(value).map_err(|e| RecordError::Content {
            path: path.clone(),
            why: format!("cannot encode a {topic} message: {e}"),
        })?;
        self.sequence = self.sequence.wrapping_add(1);
        let ns = encode::nanos(t);
        mcap.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time: ns,
                publish_time: ns,
            },
            &data,
        )
        .map_err(|source| RecordError::Write {
            path: path.clone(),
            source,
        })?;
        *self.counts.entry(topic).or_insert(0) += 1;
        if topic == topics::MAP {
            self.map_message = Some((ns, data.clone()));
        }
        if let Some(live) = &mut self.live {
            live.message(topic, ns, &data);
            if self.last_map_sent.elapsed() >= LIVE_MAP_PERIOD
                && let Some((t, map)) = &self.map_message
            {
                live.message(topics::MAP, *t, map);
                self.last_map_sent = Instant::now();
            }
        }
        if self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
        }
        Ok(())
    }

    /// Also sends everything from now on to `live` (the channels and the scene map at once).
    pub fn set_live(&mut self, mut live: Box<dyn LiveSink>) {
        live.channels(&self.schemas);
        if let Some((t, map)) = &self.map_message {
            live.message(topics::MAP, *t, map);
        }
        self.last_map_sent = Instant::now();
        self.live = Some(live);
    }

    /// Closes the current chunk and flushes it to the file: everything written so far
    /// survives a crash.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        if let Some(m) = self.mcap.as_mut() {
            m.flush().map_err(|source| RecordError::Write {
                path: self.path.clone(),
                source,
            })?;
        }
        Ok(())
    }

    fn map(&mut self, scenario: &Scenario) -> Result<(), RecordError> {
        let (lo, hi) = (scenario.workspace.min, scenario.workspace.max);
        let mut ws = entity(0.0, "workspace");
        let corners = [lo, Point2::new(hi.x, lo.y), hi, Point2::new(lo.x, hi.y)];
        push(
            &mut ws,
            "lines",
            line(1, &corners, 0.0, 2.0, rgba([0.3, 0.3, 0.3], 1.0)),
        );
        let mut entities = vec![ws];
        for o in &scenario.obstacles {
            let mut e = entity(0.0, &format!("obstacle/{}", o.name));
            let water = o.kind.contains("reservoir") || o.kind.contains("lake");
            let c = if water {
                [0.35, 0.6, 0.9]
            } else {
                [0.6, 0.5, 0.35]
            };
            push(&mut e, "lines", line(1, &o.polygon, 0.0, 3.0, rgba(c, 1.0)));
            let n = o.polygon.len().max(1) as f64;
            let centre = Point2::new(
                o.polygon.iter().map(|p| p.x).sum::<f64>() / n,
                o.polygon.iter().map(|p| p.y).sum::<f64>() / n,
            );
            push(&mut e, "texts", text(centre, 1.0, &o.name, 12.0));
            entities.push(e);
        }
        for (m, t) in scenario.targets.iter().enumerate() {
            if t.is_static() {
                let mut e = entity(0.0, &format!("region/{}", t.name));
                let p = t.motion.start();
                let c = TARGET_COLOURS[m % TARGET_COLOURS.len()];
                push(
                    &mut e,
                    "cylinders",
                    disc(p, scenario.params.proximity, 0.0, rgba(c, 0.3)),
                );
                push(
                    &mut e,
                    "texts",
                    text(p, 2.0, &format!("{} ({})", t.name, t.kind), 12.0),
                );
                entities.push(e);
            }
        }
        self.put(
            topics::MAP,
            0.0,
            &json!({"deletions": [], "entities": entities}),
        )
    }

    /// Records one step's observation (raw, poses and 3D scene).
    pub fn observation(&mut self, t: f64, obs: &Observation) -> Result<(), RecordError> {
        self.put(
            topics::OBSERVATION,
            t,
            &encode::observation(t, self.step, obs),
        )?;
        self.step += 1;
        let look = &mut self.look;
        for (n, p) in obs.robots.iter().enumerate() {
            if let (Some(p), Some(slot)) = (p, look.robot_last.get_mut(n)) {
                *slot = *p;
            }
        }
        for (m, p) in obs.targets.iter().enumerate() {
            if let (Some(p), Some(slot)) = (p, look.target_last.get_mut(m)) {
                *slot = *p;
            }
        }
        for &n in &obs.failures {
            if let Some(f) = look.failed.get_mut(n) {
                *f = true;
            }
        }
        let robot_z: Vec<f64> = look
            .robot_ground
            .iter()
            .map(|g| if *g { 0.0 } else { 20.0 })
            .collect();
        let robots = poses(t, &look.robot_last, &robot_z);
        let targets = poses(t, &look.target_last, &vec![0.0; look.target_last.len()]);
        let mut entities = Vec::new();
        for (n, p) in look.robot_last.iter().enumerate() {
            let name = look.names.robot(n);
            let mut e = entity(t, &format!("robot/{name}"));
            let colour = if look.failed[n] {
                rgba([0.6, 0.6, 0.6], 1.0)
            } else {
                rgba(TYPE_COLOURS[look.robot_type[n] % TYPE_COLOURS.len()], 1.0)
            };
            let body = json!({"pose": pose_at(p.x, p.y, robot_z[n]),
                "size": {"x": 10.0, "y": 10.0, "z": 6.0}, "color": colour});
            push(
                &mut e,
                if look.robot_ground[n] {
                    "cubes"
                } else {
                    "spheres"
                },
                body,
            );
            push(&mut e, "texts", text(*p, robot_z[n] + 10.0, &name, 12.0));
            entities.push(e);
        }
        for (m, p) in look.target_last.iter().enumerate() {
            if look.target_static[m] {
                continue;
            }
            let name = look.names.target(m);
            let mut e = entity(t, &format!("target/{name}"));
            let alpha = if t >= look.target_appears[m] {
                1.0
            } else {
                0.25
            };
            let c = TARGET_COLOURS[m % TARGET_COLOURS.len()];
            push(
                &mut e,
                "spheres",
                json!({"pose": pose_at(p.x, p.y, 0.0),
                    "size": {"x": 12.0, "y": 12.0, "z": 12.0}, "color": rgba(c, alpha)}),
            );
            push(&mut e, "texts", text(*p, 12.0, &name, 14.0));
            entities.push(e);
        }
        self.put(topics::ROBOTS, t, &robots)?;
        self.put(topics::TARGETS, t, &targets)?;
        self.put(
            topics::SCENE,
            t,
            &json!({"deletions": [], "entities": entities}),
        )
    }

    /// Records the commands of one step.
    pub fn dispatch(&mut self, t: f64, commands: &[Command]) -> Result<(), RecordError> {
        let v = encode::dispatch(t, commands, &self.look.names);
        self.put(topics::DISPATCH, t, &v)
    }

    /// Records a loop event (and its log line; forecasts also as 3D paths and regions).
    pub fn event(&mut self, ev: &RunEvent<'_>) -> Result<(), RecordError> {
        if let RunEvent::Forecasts { time, forecasts } = *ev {
            return self.forecasts(time, forecasts);
        }
        if let Some(v) = encode::event(ev, &self.look.names) {
            let t = v["time"].as_f64().unwrap_or(0.0);
            self.put(topics::EVENT, t, &v)?;
            if let RunEvent::Replanned { event, plan } = *ev {
                let p = encode::plan_record(
                    event.time,
                    &encode::reason_name(event.reason),
                    event.adopted,
                    plan,
                    &self.look.names,
                );
                self.put(topics::PLAN, event.time, &p)?;
            }
            if let Some((level, line)) = encode::log_line(ev, &self.look.names) {
                self.log(t, level, &line)?;
            }
        }
        Ok(())
    }

    fn forecasts(&mut self, t: f64, forecasts: &[Forecast]) -> Result<(), RecordError> {
        let v = encode::forecast(t, forecasts, &self.look.names);
        self.put(topics::FORECAST, t, &v)?;
        let mut entities = Vec::new();
        for (m, f) in forecasts.iter().enumerate() {
            if self.look.target_static.get(m).copied().unwrap_or(true) {
                continue;
            }
            let c = TARGET_COLOURS[m % TARGET_COLOURS.len()];
            let mut e = entity(t, &format!("forecast/{}", self.look.names.target(m)));
            let mut path = vec![f.origin];
            path.extend(f.path.iter().copied());
            push(&mut e, "lines", line(0, &path, 0.5, 1.5, rgba(c, 0.9)));
            for h in (9..f.path.len()).step_by(10) {
                if f.radius[h].is_finite() {
                    push(
                        &mut e,
                        "cylinders",
                        disc(f.path[h], f.radius[h], 0.2, rgba(c, 0.08)),
                    );
                }
            }
            entities.push(e);
        }
        self.put(
            topics::FORECASTS,
            t,
            &json!({"deletions": [], "entities": entities}),
        )
    }

    /// Writes a log line (`level` as `foxglove.Log`: 1 debug, 2 info, 3 warning, 4 error).
    pub fn log(&mut self, t: f64, level: u8, message: &str) -> Result<(), RecordError> {
        let v = json!({"timestamp": stamp(t), "level": level, "message": message,
            "name": "umbrella", "file": "", "line": 0});
        self.put(topics::LOG, t, &v)
    }

    /// Messages per topic so far.
    pub fn stats(&self) -> RecordStats {
        RecordStats {
            path: self.path.clone(),
            messages: self
                .counts
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect(),
            total: self.counts.values().sum(),
        }
    }

    /// Writes the final report (when the run produced one) and closes the file (summary,
    /// indexes, footer).
    pub fn finish(&mut self, report: Option<&RunReport>) -> Result<RecordStats, RecordError> {
        if let Some(r) = report {
            let v = serde_json::to_value(r).map_err(|e| RecordError::Content {
                path: self.path.clone(),
                why: format!("cannot encode the run report: {e}"),
            })?;
            self.log(
                r.end_time,
                2,
                &format!(
                    "run finished at t={:.0}s: {}/{} subtasks, average makespan {:.1} s",
                    r.end_time, r.subtasks_completed, r.subtasks_total, r.average_makespan
                ),
            )?;
            self.put(topics::REPORT, r.end_time, &v)?;
        }
        let stats = self.stats();
        if let Some(mut m) = self.mcap.take() {
            m.finish().map_err(|source| RecordError::Write {
                path: self.path.clone(),
                source,
            })?;
            let mut w = m.into_inner();
            w.flush().map_err(|source| RecordError::Io {
                path: self.path.clone(),
                source,
            })?;
        }
        Ok(stats)
    }
}

/// A [`Link`] decorator that records everything passing through it and forwards to `inner`.
///
/// A write failure does not stop the loop mid-step: it is kept and returned by the next
/// `dispatch` or `observe` as a [`LinkError`], so the run ends with a clear error.
pub struct RecordingLink<L: Link, W: Write + Seek = BufWriter<File>> {
    inner: L,
    recorder: Recorder<W>,
    error: Option<RecordError>,
}

impl<L: Link> RecordingLink<L> {
    /// Records to a new file at `path` (see [`Recorder::create`]).
    pub fn create(
        inner: L,
        path: &Path,
        scenario: &Scenario,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, RecordError> {
        Ok(RecordingLink {
            inner,
            recorder: Recorder::create(path, scenario, metadata)?,
            error: None,
        })
    }
}

impl<L: Link, W: Write + Seek> RecordingLink<L, W> {
    /// The wrapped link.
    pub fn inner(&self) -> &L {
        &self.inner
    }

    /// The wrapped link, mutably.
    pub fn inner_mut(&mut self) -> &mut L {
        &mut self.inner
    }

    /// The recorder (to log lines of your own).
    pub fn recorder(&mut self) -> &mut Recorder<W> {
        &mut self.recorder
    }

    /// Closes the recording (with the final report, if any) and hands back the inner link.
    pub fn finish(mut self, report: Option<&RunReport>) -> Result<(L, RecordStats), RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        let stats = self.recorder.finish(report)?;
        Ok((self.inner, stats))
    }

    fn pending_error(&mut self) -> Result<(), LinkError> {
        match self.error.take() {
            Some(e) => Err(recording_failed(e)),
            None => Ok(()),
        }
    }
}

/// A write failure as the loop sees it.
fn recording_failed(e: RecordError) -> LinkError {
    LinkError::Recording {
        file: "recording",
        source: Box::new(e),
    }
}

impl<L: Link, W: Write + Seek> Link for RecordingLink<L, W> {
    fn dispatch(&mut self, time: f64, commands: &[Command]) -> Result<(), LinkError> {
        self.pending_error()?;
        self.recorder
            .dispatch(time, commands)
            .map_err(recording_failed)?;
        self.inner.dispatch(time, commands)
    }

    fn observe(&mut self, time: f64) -> Result<Observation, LinkError> {
        self.pending_error()?;
        let obs = self.inner.observe(time)?;
        self.recorder
            .observation(time, &obs)
            .map_err(recording_failed)?;
        Ok(obs)
    }

    fn report(&mut self, event: &RunEvent<'_>) {
        if self.error.is_none()
            && let Err(e) = self.recorder.event(event)
        {
            self.error = Some(e);
        }
        self.inner.report(event);
    }
}
