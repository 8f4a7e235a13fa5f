//! Offline runs from an LCM log (`lcm-logger` format): [`LogLink`] is the [`LcmLink`] fed by a
//! log instead of the bus, always on the mocap clock, so the loop steps through the log's
//! mocap messages as fast as it plans. Task requests in the log are replayed at their place
//! among the frames. What the link publishes is kept in memory, and the dispatches the log
//! holds (those of the recorded run) are kept too, so a replay can be compared with the run
//! it replays ([`LogLink::compare`]).

use std::path::Path;
use std::time::Duration;

use planner::online::{OnlinePlanner, Progress, RunReport};
use planner::scene::Scenario;

use crate::channels;
use crate::link::{BridgeError, BridgeLink, Bus, BusMessage, Clock, LcmLink, LinkConfig, is_input};
use crate::log::{LogReader, Resync};
use crate::mapping::BodyMap;
use crate::types::optitrack::OptitrackFrame;
use crate::types::umbrella::{BodyPose, Dispatch, RunInfo, RunInfoV1};

/// A [`Bus`] reading a log: input channels in log order, publications kept in memory.
pub struct LogBus {
    reader: LogReader<std::fs::File>,
    ended: bool,
    /// Decoded `UMBRELLA_DISPATCH_*` messages found in the log.
    pub logged_dispatches: Vec<Dispatch>,
    /// What the link published: (channel, bytes).
    pub published: Vec<(String, Vec<u8>)>,
    /// Why the log ended early (a corrupt tail), if it did.
    pub error: Option<String>,
}

impl Bus for LogBus {
    fn recv(&mut self, _wait: Duration) -> Result<Option<BusMessage>, BridgeError> {
        while !self.ended {
            match self.reader.next_event() {
                Ok(Some(e)) => {
                    if is_input(&e.channel) {
                        return Ok(Some(BusMessage {
                            channel: e.channel,
                            data: e.data,
                        }));
                    }
                    if e.channel.starts_with(channels::DISPATCH_PREFIX)
                        && let Ok(d) = Dispatch::decode(&e.data)
                    {
                        self.logged_dispatches.push(d);
                    }
                }
                Ok(None) => self.ended = true,
                Err(e) => {
                    // lcm-logger stopped by a signal can leave a truncated last event.
                    self.error = Some(e.to_string());
                    self.ended = true;
                }
            }
        }
        Ok(None)
    }

    fn publish(&mut self, channel: &str, data: &[u8]) -> Result<(), BridgeError> {
        self.published.push((channel.to_string(), data.to_vec()));
        Ok(())
    }

    fn ended(&self) -> bool {
        self.ended
    }
}

/// The link of an offline run from a log.
pub type LogLink = LcmLink<LogBus>;

/// How a replay's dispatches compare with the logged run's, per robot: the sequences of
/// distinct steps (kind, target, action, subtask).
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplayCheck {
    /// Per robot: (name, steps in the log, steps in the replay, identical).
    pub robots: Vec<(String, usize, usize, bool)>,
    /// Dispatch messages in the log.
    pub logged_dispatches: usize,
}

impl ReplayCheck {
    /// Whether the log held dispatches and every robot's steps are the same in the replay.
    pub fn identical(&self) -> bool {
        self.logged_dispatches > 0 && self.robots.iter().all(|r| r.3)
    }
}

/// The first `umbrella.run_info_t` of a log (written by `umbrella bridge lcm`), if any. A log
/// of an older bridge holds the version-1 layout (no `config`): it is read with `config`
/// empty, and a replay rebuilds the run from `argv`.
pub fn read_run_info(path: &Path) -> Result<Option<RunInfo>, BridgeError> {
    let mut reader = LogReader::open(path)?.with_resync(Resync::Scan);
    while let Ok(Some(e)) = reader.next_event() {
        if e.channel != channels::RUN_INFO {
            continue;
        }
        if let Ok(info) = RunInfo::decode(&e.data) {
            return Ok(Some(info));
        }
        if let Ok(v1) = RunInfoV1::decode(&e.data) {
            return Ok(Some(RunInfo {
                utime: v1.utime,
                scene: v1.scene,
                scene_toml: v1.scene_toml,
                map_toml: v1.map_toml,
                argv: v1.argv,
                config: String::new(),
            }));
        }
    }
    Ok(None)
}

/// Mission duration of a log: seconds from its first to its last mocap message.
pub fn log_duration(path: &Path) -> Result<f64, BridgeError> {
    let mut reader = LogReader::open(path)?.with_resync(Resync::Scan);
    let (mut first, mut last) = (None::<i64>, None::<i64>);
    // A corrupt or truncated tail ends the scan, as it ends the replay.
    while let Ok(Some(e)) = reader.next_event() {
        let utime = if e.channel == channels::OPTITRACK_FRAMES {
            OptitrackFrame::decode(&e.data).ok().map(|f| f.utime)
        } else if e.channel.starts_with(crate::link::BODY_POSE_PREFIX) {
            BodyPose::decode(&e.data).ok().map(|p| p.utime)
        } else {
            None
        };
        if let Some(u) = utime {
            first.get_or_insert(u);
            last = Some(last.map_or(u, |l: i64| l.max(u)));
        }
    }
    match (first, last) {
        (Some(f), Some(l)) => Ok((l - f) as f64 * 1e-6),
        _ => Err(BridgeError::Config(format!(
            "log {}: no mocap messages ({} or {}*)",
            path.display(),
            channels::OPTITRACK_FRAMES,
            crate::link::BODY_POSE_PREFIX
        ))),
    }
}

impl LcmLink<LogBus> {
    /// A link reading the log at `path`; `cfg.clock` is forced to [`Clock::Mocap`].
    pub fn open(
        path: &Path,
        scenario: &Scenario,
        map: BodyMap,
        mut cfg: LinkConfig,
    ) -> Result<LogLink, BridgeError> {
        cfg.clock = Clock::Mocap;
        let bus = LogBus {
            reader: LogReader::open(path)?.with_resync(Resync::Scan),
            ended: false,
            logged_dispatches: Vec::new(),
            published: Vec::new(),
            error: None,
        };
        LcmLink::with_bus(bus, scenario, map, cfg)
    }

    /// Compares the replay's dispatches with the logged ones.
    pub fn compare(&self) -> ReplayCheck {
        type Step = (i8, String, String, i32);
        fn steps<'a>(ds: impl Iterator<Item = &'a Dispatch>, robot: &str) -> Vec<Step> {
            let mut v: Vec<Step> = Vec::new();
            for d in ds.filter(|d| d.robot == robot) {
                let s = (d.kind, d.target.clone(), d.action.clone(), d.subtask_id);
                if v.last() != Some(&s) {
                    v.push(s);
                }
            }
            v
        }
        let bus = self.bus();
        let replayed: Vec<Dispatch> = bus
            .published
            .iter()
            .filter(|(c, _)| c.starts_with(channels::DISPATCH_PREFIX))
            .filter_map(|(_, d)| Dispatch::decode(d).ok())
            .collect();
        let names: Vec<String> = self
            .scenario()
            .robots
            .iter()
            .map(|r| r.name.clone())
            .collect();
        let robots = names
            .into_iter()
            .map(|name| {
                let a = steps(bus.logged_dispatches.iter(), &name);
                let b = steps(replayed.iter(), &name);
                let same = a == b;
                (name, a.len(), b.len(), same)
            })
            .collect();
        ReplayCheck {
            robots,
            logged_dispatches: bus.logged_dispatches.len(),
        }
    }
}

/// Runs `planner` offline on the log at `path` and returns the run's report and how its
/// dispatches compare with the logged ones. Build the planner with `opts.max_time` at most
/// [`log_duration`]: past the log's last mocap message every body is stale.
pub fn replay_log(
    path: &Path,
    scenario: &Scenario,
    map: BodyMap,
    cfg: LinkConfig,
    planner: &mut OnlinePlanner<'_>,
    progress: &mut dyn FnMut(&Progress),
) -> Result<(RunReport, ReplayCheck), BridgeError> {
    let mut link = LogLink::open(path, scenario, map, cfg)?;
    let report = planner
        .run(&mut link, progress)
        .map_err(BridgeError::Planner)?;
    link.finish(&report)?;
    Ok((report, link.compare()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::log::LogWriter;

    fn log_with(data: &[u8]) -> tempfile::TempPath {
        let path = tempfile::NamedTempFile::new().unwrap().into_temp_path();
        let mut w = LogWriter::create(&path).unwrap();
        w.write_event(1, channels::RUN_INFO, data).unwrap();
        w.flush().unwrap();
        path
    }

    #[test]
    fn run_info_of_either_layout_is_read() {
        let v1 = RunInfoV1 {
            utime: 1,
            scene: "lab".into(),
            scene_toml: "name = \"lab\"".into(),
            map_toml: String::new(),
            argv: "[\"bridge\",\"lcm\"]".into(),
        };
        // The two layouts differ on the wire (a member more changes the fingerprint).
        assert_ne!(RunInfo::FINGERPRINT, RunInfoV1::FINGERPRINT);
        let old = read_run_info(&log_with(&v1.encode())).unwrap().unwrap();
        assert_eq!(
            (old.scene.as_str(), old.argv.as_str()),
            ("lab", v1.argv.as_str())
        );
        assert!(
            old.config.is_empty(),
            "a version-1 log has no configuration"
        );
        let v2 = RunInfo {
            config: "{\"version\":2}".into(),
            ..old
        };
        let new = read_run_info(&log_with(&v2.encode())).unwrap().unwrap();
        assert_eq!(new, v2);
        assert!(read_run_info(&log_with(b"garbage")).unwrap().is_none());
    }
}
