//! Reading recordings back: one streaming pass over the file (no index needed, so files cut
//! short by a crash read up to their last complete chunk with [`read_lenient`]).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use nalgebra::Point2;
use serde_json::Value;

use super::encode::decode_observation;
use super::{METADATA_NAME, RecordError, meta, topics};
use crate::online::{ExecutedSubtask, Observation, ReplanEvent, ReplanReason, RunReport};
use crate::scene::Scenario;

/// Largest record the reader accepts (a corrupt length field must not allocate gigabytes).
const RECORD_LIMIT: usize = 256 * 1024 * 1024;

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// The `umbrella.run` metadata (empty when the file has none).
    pub metadata: BTreeMap<String, String>,
    /// Messages per topic, every topic of the file listed.
    pub counts: BTreeMap<String, u64>,
    /// Observations in step order, with their times.
    pub observations: Vec<(f64, Observation)>,
    /// `umbrella.Dispatch` records in order.
    pub dispatches: Vec<Value>,
    /// `umbrella.Event` records in order.
    pub events: Vec<Value>,
    /// `umbrella.Forecast` records in order.
    pub forecasts: Vec<Value>,
    /// `umbrella.Plan` records in order.
    pub plans: Vec<Value>,
    /// The final `umbrella.RunReport` record, if the run finished.
    pub report: Option<Value>,
    /// Robot positions per robot, per step (from `/robots`).
    pub robot_tracks: Vec<Vec<Point2<f64>>>,
    /// Target positions per target, per step (from `/targets`).
    pub target_tracks: Vec<Vec<Point2<f64>>>,
}

/// Reads a whole recording; a truncated or corrupt file is an error naming the file, the byte
/// offset and how much was read.
pub fn read(path: &Path) -> Result<Recording, RecordError> {
    let (rec, err) = read_lenient(path)?;
    match err {
        Some(e) => Err(e),
        None if rec.metadata.is_empty() => Err(RecordError::Content {
            path: path.display().to_string(),
            why: format!(
                "valid MCAP, but no `{METADATA_NAME}` metadata: not an UMBRELLA recording"
            ),
        }),
        None => Ok(rec),
    }
}

/// Reads as much of a recording as is readable: everything before the first damaged or
/// missing record, with the error that stopped the reading (if any). Only a file that cannot
/// be opened is an outright error.
pub fn read_lenient(path: &Path) -> Result<(Recording, Option<RecordError>), RecordError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| RecordError::Io {
        path: name.clone(),
        source,
    })?;
    let mut rec = Recording {
        path: path.to_path_buf(),
        ..Recording::default()
    };
    let err = stream(BufReader::new(file), &name, &mut rec).err();
    Ok((rec, err))
}

/// IEEE CRC-32 (MCAP's chunk checksum), table-driven.
fn crc32(data: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut crc = !0u32;
    for &b in data {
        crc = TABLE[((crc ^ b as u32) & 0xff) as usize] ^ (crc >> 8);
    }
    !crc
}

/// What the stream has seen so far.
struct Stream<'a> {
    name: &'a str,
    channels: BTreeMap<u16, String>,
    offset: u64,
    messages: u64,
}

impl Stream<'_> {
    fn corrupt(&self, why: String) -> RecordError {
        RecordError::Corrupt {
            path: self.name.to_string(),
            why: format!(
                "{why} (near byte {}, after {} messages)",
                self.offset, self.messages
            ),
        }
    }

    /// One record of the file, or of a chunk.
    fn record(&mut self, rec: &mut Recording, opcode: u8, data: &[u8]) -> Result<(), RecordError> {
        use mcap::records::op;
        if opcode == op::CHUNK {
            return self.chunk(rec, data);
        }
        // Attachments are not used, and the mcap crate's attachment parser slices without
        // checking lengths (it panics on a short record): skip them unparsed.
        if opcode == op::ATTACHMENT {
            return Ok(());
        }
        let record = mcap::parse_record(opcode, data).map_err(|e| {
            self.corrupt(format!("corrupt MCAP record (opcode {opcode:#04x}): {e}"))
        })?;
        match record {
            Record::Channel(c) => {
                rec.counts.entry(c.topic.clone()).or_insert(0);
                self.channels.insert(c.id, c.topic);
            }
            Record::Metadata(m) if m.name == METADATA_NAME => rec.metadata = m.metadata,
            Record::Message { header, data } => {
                let topic = self
                    .channels
                    .get(&header.channel_id)
                    .cloned()
                    .ok_or_else(|| {
                        self.corrupt(format!(
                            "message on channel {} that was never declared",
                            header.channel_id
                        ))
                    })?;
                self.messages += 1;
                *rec.counts.entry(topic.clone()).or_insert(0) += 1;
                take_message(rec, &topic, &data).map_err(|why| RecordError::Content {
                    path: self.name.to_string(),
                    why: format!("message {} on {topic}: {why}", self.messages),
                })?;
            }
            _ => {}
        }
        Ok(())
    }

    /// A chunk, read here rather than by the mcap crate's reader (whose chunk walk subtracts a
    /// record's claimed length from what is left without checking it, and panics on a length
    /// that runs past the chunk): sizes and the CRC checked, then each record bounds-checked.
    fn chunk(&mut self, rec: &mut Recording, data: &[u8]) -> Result<(), RecordError> {
        let record = mcap::parse_record(mcap::records::op::CHUNK, data)
            .map_err(|e| self.corrupt(format!("corrupt MCAP chunk: {e}")))?;
        let Record::Chunk { header, data } = record else {
            return Err(self.corrupt("corrupt MCAP chunk".into()));
        };
        if !header.compression.is_empty() {
            return Err(self.corrupt(format!(
                "compressed with `{}`, which this build does not read (recordings are \
                 written uncompressed; decompress with `mcap convert --compression none`)",
                header.compression
            )));
        }
        if header.uncompressed_size != data.len() as u64 {
            return Err(self.corrupt(format!(
                "corrupt MCAP chunk: {} bytes of records, but its header says {}",
                data.len(),
                header.uncompressed_size
            )));
        }
        if header.uncompressed_crc != 0 {
            let calculated = crc32(&data);
            if calculated != header.uncompressed_crc {
                return Err(self.corrupt(format!(
                    "corrupt MCAP chunk: CRC {calculated:#010x} of its records, {:#010x} saved",
                    header.uncompressed_crc
                )));
            }
        }
        let mut rest: &[u8] = &data;
        while !rest.is_empty() {
            let Some((&[opcode], tail)) = rest.split_first_chunk::<1>() else {
                break;
            };
            let Some((len, tail)) = tail.split_first_chunk::<8>() else {
                return Err(self.corrupt(format!(
                    "corrupt MCAP chunk: {} stray bytes at its end",
                    rest.len()
                )));
            };
            let len = u64::from_le_bytes(*len);
            if len > tail.len() as u64 {
                return Err(self.corrupt(format!(
                    "corrupt MCAP chunk: a record (opcode {opcode:#04x}) of {len} bytes, only {} \
                     left in the chunk",
                    tail.len()
                )));
            }
            let (body, tail) = tail.split_at(len as usize);
            if opcode == mcap::records::op::CHUNK {
                return Err(self.corrupt("corrupt MCAP chunk: a chunk inside a chunk".into()));
            }
            self.record(rec, opcode, body)?;
            rest = tail;
        }
        Ok(())
    }
}

fn stream(mut source: impl Read, name: &str, rec: &mut Recording) -> Result<(), RecordError> {
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(RECORD_LIMIT)
            .with_emit_chunks(true),
    );
    let mut st = Stream {
        name,
        channels: BTreeMap::new(),
        offset: 0,
        messages: 0,
    };
    while let Some(event) = reader.next_event() {
        let event = event.map_err(|e| {
            st.corrupt(match e {
                mcap::McapError::UnexpectedEof => {
                    "truncated MCAP file: it ends inside a record (was the run interrupted?)"
                        .to_string()
                }
                mcap::McapError::BadMagic => "not an MCAP file (bad magic bytes)".to_string(),
                mcap::McapError::UnsupportedCompression(c) => format!(
                    "compressed with `{c}`, which this build does not read (recordings are \
                     written uncompressed; decompress with `mcap convert --compression none`)"
                ),
                other => format!("corrupt or truncated MCAP file: {other}"),
            })
        })?;
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let buf = reader.insert(need);
                let n = loop {
                    match source.read(buf) {
                        Ok(n) => break n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        Err(source) => {
                            return Err(RecordError::Io {
                                path: name.to_string(),
                                source,
                            });
                        }
                    }
                };
                st.offset += n as u64;
                reader.notify_read(n);
            }
            LinearReadEvent::Record { opcode, data } => st.record(rec, opcode, data)?,
        }
    }
    Ok(())
}

fn poses(v: &Value) -> Result<Vec<Point2<f64>>, String> {
    v["poses"]
        .as_array()
        .ok_or("no `poses` array")?
        .iter()
        .map(|p| {
            let pos = &p["position"];
            match (pos["x"].as_f64(), pos["y"].as_f64()) {
                (Some(x), Some(y)) => Ok(Point2::new(x, y)),
                _ => Err(format!("bad pose {p}")),
            }
        })
        .collect()
}

fn append_tracks(tracks: &mut Vec<Vec<Point2<f64>>>, points: Vec<Point2<f64>>) {
    if tracks.len() < points.len() {
        tracks.resize(points.len(), Vec::new());
    }
    for (track, p) in tracks.iter_mut().zip(points) {
        track.push(p);
    }
}

fn take_message(rec: &mut Recording, topic: &str, data: &[u8]) -> Result<(), String> {
    let known = topics::ALL.iter().any(|(t, _)| *t == topic);
    if !known {
        return Ok(()); // someone else's channel: counted, not interpreted
    }
    let v: Value = serde_json::from_slice(data).map_err(|e| format!("not JSON: {e}"))?;
    match topic {
        topics::OBSERVATION => rec.observations.push(decode_observation(&v)?),
        topics::DISPATCH => rec.dispatches.push(v),
        topics::EVENT => rec.events.push(v),
        topics::FORECAST => rec.forecasts.push(v),
        topics::PLAN => rec.plans.push(v),
        topics::REPORT => rec.report = Some(v),
        topics::ROBOTS => append_tracks(&mut rec.robot_tracks, poses(&v)?),
        topics::TARGETS => append_tracks(&mut rec.target_tracks, poses(&v)?),
        _ => {}
    }
    Ok(())
}

fn content(rec: &Recording, why: String) -> RecordError {
    RecordError::Content {
        path: rec.path.display().to_string(),
        why,
    }
}

impl Recording {
    /// A metadata value.
    pub fn meta(&self, key: &str) -> Result<&str, RecordError> {
        self.metadata.get(key).map(String::as_str).ok_or_else(|| {
            content(
                self,
                format!("the `{METADATA_NAME}` metadata has no `{key}`"),
            )
        })
    }

    /// The recorded scene, parsed from the scene text the recording carries.
    pub fn scenario(&self) -> Result<Scenario, RecordError> {
        let text = self.meta(meta::SCENE_TOML)?;
        let origin = format!("{} (recorded scene)", self.path.display());
        Scenario::from_toml_str(text, &origin).map_err(|e| content(self, e.to_string()))
    }

    /// The run's final report with its tracks; an error when the run did not finish.
    pub fn run_report(&self) -> Result<RunReport, RecordError> {
        let v = self.report.as_ref().ok_or_else(|| {
            content(
                self,
                "no final run report: the run did not finish (interrupted?)".into(),
            )
        })?;
        decode_report(v, self.robot_tracks.clone(), self.target_tracks.clone())
            .map_err(|why| content(self, format!("bad run report: {why}")))
    }
}

fn num_or_inf(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::INFINITY)
}

fn text(v: &Value, key: &str) -> Result<String, String> {
    v[key]
        .as_str()
        .map(String::from)
        .ok_or_else(|| format!("`{key}` is not a string"))
}

fn number(v: &Value, key: &str) -> Result<f64, String> {
    v[key]
        .as_f64()
        .ok_or_else(|| format!("`{key}` is not a number"))
}

fn count(v: &Value, key: &str) -> Result<usize, String> {
    v[key]
        .as_u64()
        .map(|n| n as usize)
        .ok_or_else(|| format!("`{key}` is not a count"))
}

fn list<'v>(v: &'v Value, key: &str) -> Result<&'v Vec<Value>, String> {
    v[key]
        .as_array()
        .ok_or_else(|| format!("`{key}` is not an array"))
}

fn pairs(v: &Value, key: &str) -> Result<Vec<(String, f64)>, String> {
    list(v, key)?
        .iter()
        .map(|p| match (p[0].as_str(), p[1].as_f64()) {
            (Some(s), Some(x)) => Ok((s.to_string(), x)),
            _ => Err(format!("`{key}` holds a bad pair {p}")),
        })
        .collect()
}

/// [`pairs`], or none when `key` is absent.
/// The report's `held` spans (none when absent).
fn held_spans(v: &Value) -> Result<Vec<crate::online::HeldSpan>, String> {
    let Some(spans) = v.get("held") else {
        return Ok(Vec::new());
    };
    spans
        .as_array()
        .ok_or("`held` is not an array")?
        .iter()
        .map(|s| {
            Ok(crate::online::HeldSpan {
                from: number(s, "from")?,
                seconds: number(s, "seconds")?,
                reason: text(s, "reason")?,
            })
        })
        .collect()
}

fn optional_pairs(v: &Value, key: &str) -> Result<Vec<(String, f64)>, String> {
    if v.get(key).is_none() {
        return Ok(Vec::new());
    }
    pairs(v, key)
}

/// Parses a replan reason as `ReplanReason` serialises it.
pub(crate) fn parse_reason(s: &str) -> Option<ReplanReason> {
    Some(match s {
        "initial" => ReplanReason::Initial,
        "new-task" => ReplanReason::NewTask,
        "robot-failure" => ReplanReason::RobotFailure,
        "degradation" => ReplanReason::Degradation,
        "periodic" => ReplanReason::Periodic,
        _ => return None,
    })
}

fn decode_report(
    v: &Value,
    robot_tracks: Vec<Vec<Point2<f64>>>,
    target_tracks: Vec<Vec<Point2<f64>>>,
) -> Result<RunReport, String> {
    let replans = list(v, "replans")?
        .iter()
        .map(|r| {
            let reason = text(r, "reason")?;
            Ok(ReplanEvent {
                time: number(r, "time")?,
                reason: parse_reason(&reason)
                    .ok_or_else(|| format!("unknown replan reason `{reason}`"))?,
                adopted: r["adopted"].as_bool().ok_or("`adopted` is not a bool")?,
                nodes: count(r, "nodes")?,
                eta_new: num_or_inf(&r["eta_new"]),
                mean_new: num_or_inf(&r["mean_new"]),
                eta_current: num_or_inf(&r["eta_current"]),
                mean_current: num_or_inf(&r["mean_current"]),
                pending: count(r, "pending")?,
                search_s: number(r, "search_s")?,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let executed = list(v, "executed")?
        .iter()
        .map(|e| {
            Ok(ExecutedSubtask {
                proposition: text(e, "proposition")?,
                task: text(e, "task")?,
                start: number(e, "start")?,
                end: number(e, "end")?,
                robots: list(e, "robots")?
                    .iter()
                    .map(|r| r.as_str().map(String::from).ok_or("bad robot name"))
                    .collect::<Result<_, _>>()?,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let completion_times = v["completion_times"]
        .as_object()
        .ok_or("`completion_times` is not an object")?
        .iter()
        .map(|(k, t)| {
            t.as_f64()
                .map(|t| (k.clone(), t))
                .ok_or_else(|| format!("completion time of {k} is not a number"))
        })
        .collect::<Result<std::collections::BTreeMap<String, f64>, String>>()?;
    Ok(RunReport {
        scene: text(v, "scene")?,
        average_makespan: number(v, "average_makespan")?,
        task_average_makespan: crate::online::task_average(&completion_times),
        subtasks_completed: count(v, "subtasks_completed")?,
        subtasks_total: count(v, "subtasks_total")?,
        trace_accepted: v["trace_accepted"]
            .as_bool()
            .ok_or("`trace_accepted` is not a bool")?,
        replans,
        completion_times,
        executed,
        end_time: number(v, "end_time")?,
        failures: pairs(v, "failures")?,
        // Absent in recordings made before holds were reported.
        held: held_spans(v)?,
        coverage: pairs(v, "coverage")?,
        // Absent in recordings made before they were reported.
        joint_coverage: optional_pairs(v, "joint_coverage")?,
        adaptive_delta: optional_pairs(v, "adaptive_delta")?,
        robot_tracks,
        target_tracks,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MAGIC: &[u8] = b"\x89MCAP0\r\n";

    fn record(out: &mut Vec<u8>, opcode: u8, body: &[u8]) {
        out.push(opcode);
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(body);
    }

    fn string(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        out.extend_from_slice(s.as_bytes());
    }

    /// An MCAP file: header, one uncompressed chunk holding `records` (CRC `crc`), footer.
    fn file(records: &[u8], crc: u32) -> Vec<u8> {
        let mut f = MAGIC.to_vec();
        let mut header = Vec::new();
        string(&mut header, "");
        string(&mut header, "test");
        record(&mut f, 0x01, &header);
        let mut chunk = Vec::new();
        chunk.extend_from_slice(&0u64.to_le_bytes());
        chunk.extend_from_slice(&0u64.to_le_bytes());
        chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&crc.to_le_bytes());
        string(&mut chunk, "");
        chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
        chunk.extend_from_slice(records);
        record(&mut f, 0x06, &chunk);
        record(&mut f, 0x02, &[0u8; 20]);
        f.extend_from_slice(MAGIC);
        f
    }

    fn read_bytes(bytes: &[u8]) -> Result<Recording, RecordError> {
        let mut rec = Recording::default();
        stream(bytes, "t.mcap", &mut rec).map(|()| rec)
    }

    #[test]
    fn crc32_is_ieee() {
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    /// Found by fuzzing: a record inside a chunk claiming more bytes than the chunk has left
    /// (but no more than the file has) made the mcap crate's reader subtract with overflow.
    #[test]
    fn chunk_record_longer_than_its_chunk_is_an_error_not_a_panic() {
        let mut records = Vec::new();
        records.push(0x04); // a channel record...
        records.extend_from_slice(&20u64.to_le_bytes()); // ...of 20 bytes...
        records.extend_from_slice(&[0u8; 5]); // ...of which the chunk holds 5
        for crc in [0, crc32(&records)] {
            let err = read_bytes(&file(&records, crc)).unwrap_err().to_string();
            assert!(
                err.contains("t.mcap") && err.contains("only 5 left in the chunk"),
                "{err}"
            );
        }
        // A wrong CRC is reported before the records are read.
        let err = read_bytes(&file(&records, 1)).unwrap_err().to_string();
        assert!(err.contains("CRC"), "{err}");
        // The same file with a well-formed (empty) chunk reads.
        read_bytes(&file(&[], 0)).unwrap();
    }

    /// Found by reading the mcap crate: its attachment parser slices `body.len() - 4` without
    /// checking; a short attachment record is skipped, not parsed.
    #[test]
    fn short_attachment_records_do_not_panic() {
        let mut f = MAGIC.to_vec();
        let mut header = Vec::new();
        string(&mut header, "");
        string(&mut header, "test");
        record(&mut f, 0x01, &header);
        record(&mut f, 0x09, &[1, 2]);
        record(&mut f, 0x02, &[0u8; 20]);
        f.extend_from_slice(MAGIC);
        read_bytes(&f).unwrap();
        let mut records = Vec::new();
        record(&mut records, 0x09, &[]);
        read_bytes(&file(&records, 0)).unwrap();
    }
}
