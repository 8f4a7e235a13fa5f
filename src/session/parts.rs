//! Parts of sharded sweeps: `--shard K/N --partial FILE` writes one, `umbrella merge` reads
//! them all back and checks that they make one whole sweep.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail};
use planner::experiments::Shard;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The version of the part format this build writes and reads.
const VERSION: u32 = 1;

/// What a sweep's part holds besides its results.
#[derive(serde::Serialize, serde::Deserialize)]
struct Envelope<T> {
    /// The command that wrote it: `compare`, `quality` or `scale`.
    umbrella_part: String,
    /// Format version.
    version: u32,
    shard: Shard,
    /// The command line without `--shard`, `--partial`, `--json` and `--out`: every part of
    /// one sweep must have been run with the same.
    settings: Vec<String>,
    body: T,
}

/// The arguments that decide a sweep's result: the command line without the sharding flags,
/// `--json` and `--out` (how and where results are shown).
fn settings() -> Vec<String> {
    let mut out = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--shard" | "--partial" | "--out" => {
                args.next();
            }
            "--json" => {}
            _ if ["--shard=", "--partial=", "--out="]
                .iter()
                .any(|p| a.starts_with(p)) => {}
            _ => out.push(a),
        }
    }
    out
}

/// Writes part `shard` of a `kind` sweep to `path`.
pub(crate) fn write<T: Serialize>(path: &Path, kind: &str, shard: Shard, body: &T) -> Result<()> {
    let part = Envelope {
        umbrella_part: kind.to_string(),
        version: VERSION,
        shard,
        settings: settings(),
        body,
    };
    std::fs::write(path, serde_json::to_string_pretty(&part)?)
        .map_err(|e| anyhow!("--partial {}: {e}", path.display()))?;
    eprintln!(
        "{kind}: part {shard} written to {}; combine the parts with `umbrella merge`",
        path.display()
    );
    Ok(())
}

/// The kind of sweep the part at `path` belongs to.
pub(crate) fn kind(path: &Path) -> Result<String> {
    #[derive(serde::Deserialize)]
    struct Kind {
        umbrella_part: String,
    }
    let text = std::fs::read_to_string(path).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let k: Kind = serde_json::from_str(&text)
        .map_err(|e| anyhow!("{}: not a part written with --shard ({e})", path.display()))?;
    Ok(k.umbrella_part)
}

/// Reads the parts of one `kind` sweep: every part written by the same command line, each of
/// 1/N … N/N exactly once. Returns their bodies in shard order.
pub(crate) fn read_all<T: DeserializeOwned>(paths: &[PathBuf], kind: &str) -> Result<Vec<T>> {
    let mut parts: Vec<(&PathBuf, Envelope<T>)> = Vec::new();
    for path in paths {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let head: Envelope<serde::de::IgnoredAny> = serde_json::from_str(&text)
            .map_err(|e| anyhow!("{}: not a part written with --shard ({e})", path.display()))?;
        if head.umbrella_part != kind || head.version != VERSION {
            bail!(
                "{}: a `{}` part of version {}; merging `{kind}` parts of version {VERSION}",
                path.display(),
                head.umbrella_part,
                head.version
            );
        }
        let part: Envelope<T> = serde_json::from_str(&text)
            .map_err(|e| anyhow!("{}: malformed `{kind}` part ({e})", path.display()))?;
        parts.push((path, part));
    }
    let Some((first_path, first)) = parts.first() else {
        bail!("no parts given");
    };
    let count = first.shard.count;
    let mut seen: Vec<Option<&PathBuf>> = vec![None; count];
    for (path, part) in &parts {
        if part.settings != first.settings || part.shard.count != count {
            bail!(
                "{} and {} are parts of different sweeps (`{}` against `{}`)",
                first_path.display(),
                path.display(),
                first.settings.join(" "),
                part.settings.join(" ")
            );
        }
        if let Some(other) = seen[part.shard.index].replace(path) {
            bail!(
                "part {} is given twice: {} and {}",
                part.shard,
                other.display(),
                path.display()
            );
        }
    }
    let missing: Vec<String> = (0..count)
        .filter(|&k| seen[k].is_none())
        .map(|k| format!("{}/{count}", k + 1))
        .collect();
    if !missing.is_empty() {
        bail!("missing parts: {}", missing.join(", "));
    }
    parts.sort_by_key(|(_, p)| p.shard.index);
    Ok(parts.into_iter().map(|(_, p)| p.body).collect())
}
