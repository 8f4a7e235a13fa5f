//! Helpers for tests that run the official LCM peers.
//!
//! A missing peer (python `lcm`, `lcm-gen`, `lcm-logger`) or a machine
//! without a multicast route fails the test under CI, and otherwise prints
//! `skipped: ...` and lets the test return early (`test_support::require_peer`).

#![allow(dead_code)]

use lcm_bridge::Lcm;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};
use test_support::require_peer;

/// Python packages generated from `lcm/`.
pub(crate) const PACKAGES: &[&str] = &["umbrella", "optitrack", "umbrella_test"];

/// How to install the official lcm-gen.
pub(crate) const INSTALL_LCM_GEN: &str =
    "apt-get install liblcm-bin, or pip install lcm (scripts/install-test-deps.sh)";

/// How to install the official lcm-logger.
pub(crate) const INSTALL_LCM_LOGGER: &str =
    "apt-get install liblcm-bin (scripts/install-test-deps.sh)";

/// The lcm_bridge crate's directory (this module is also used by the workspace root's tests,
/// through `#[path]`).
pub(crate) fn manifest_dir() -> PathBuf {
    let m = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if m.join("lcm").is_dir() {
        m
    } else {
        m.join("lcm_bridge")
    }
}

pub(crate) fn lcm_files() -> Vec<PathBuf> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        let mut es: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        es.sort();
        for p in es {
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|e| e == "lcm") {
                out.push(p);
            }
        }
    }
    let mut v = Vec::new();
    walk(&manifest_dir().join("lcm"), &mut v);
    v
}

fn works(cmd: &mut Command) -> bool {
    cmd.stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A python3 that imports `lcm`.
pub(crate) fn python() -> Option<&'static str> {
    static PY: OnceLock<Option<String>> = OnceLock::new();
    let p = PY.get_or_init(|| {
        ["python3", "python"]
            .into_iter()
            .find(|p| works(Command::new(p).args(["-c", "import lcm"])))
            .map(str::to_string)
    });
    require_peer(
        p.as_deref(),
        "python3 with the PyPI `lcm` package",
        "pip install lcm (scripts/install-test-deps.sh)",
    )
}

/// Every distinct official lcm-gen found (by version, newest first): the one
/// on PATH and Debian's.
pub(crate) fn lcm_gens() -> Vec<String> {
    let mut found: Vec<(String, String)> = Vec::new();
    for cand in ["lcm-gen", "/usr/bin/lcm-gen"] {
        let Ok(o) = Command::new(cand).arg("--version").output() else {
            continue;
        };
        let ver = String::from_utf8_lossy(&o.stdout).trim().to_string();
        if o.status.success() && !found.iter().any(|(_, v)| *v == ver) {
            found.push((cand.to_string(), ver));
        }
    }
    // Newest first: the peer script needs `__typenames__` (lcm-gen >= 1.4).
    let key = |v: &str| -> Vec<u32> {
        v.rsplit(' ')
            .next()
            .unwrap_or("")
            .split('.')
            .filter_map(|p| p.parse().ok())
            .collect()
    };
    found.sort_by_key(|f| std::cmp::Reverse(key(&f.1)));
    found.into_iter().map(|(c, _)| c).collect()
}

/// Run `lcm-gen -p` (binary `generator`) over our .lcm files into a fresh dir.
pub(crate) fn generate_python(generator: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(generator)
        .arg("-p")
        .arg("--ppath")
        .arg(dir.path())
        .args(lcm_files())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{generator} -p failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    dir
}

/// Python types generated once per test binary by the newest official lcm-gen.
pub(crate) fn python_types() -> Option<&'static Path> {
    static DIR: OnceLock<Option<tempfile::TempDir>> = OnceLock::new();
    let d = DIR.get_or_init(|| {
        let gens = lcm_gens();
        let generator = gens.first()?;
        Some(generate_python(generator))
    });
    require_peer(
        d.as_ref().map(tempfile::TempDir::path),
        "official lcm-gen",
        INSTALL_LCM_GEN,
    )
}

pub(crate) fn peer_script() -> PathBuf {
    manifest_dir().join("tests/py/lcm_peer.py")
}

/// `python3 lcm_peer.py ARGS... PACKAGES...` with the generated types on PYTHONPATH.
pub(crate) fn peer_command(py: &str, types: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(py);
    c.arg(peer_script())
        .args(args)
        .args(PACKAGES)
        .env("PYTHONPATH", types)
        .env("PYTHONUNBUFFERED", "1");
    c
}

/// Run a peer command to completion, feeding `stdin`; returns JSON lines.
pub(crate) fn run_peer(mut cmd: Command, stdin: &str) -> Vec<serde_json::Value> {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn python peer");
    let mut sin = child.stdin.take().unwrap();
    let input = stdin.to_string();
    let writer = std::thread::spawn(move || {
        let _ = sin.write_all(input.as_bytes());
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    assert!(
        out.status.success(),
        "python peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A child process whose stdout lines arrive on a channel; killed on drop.
pub(crate) struct Peer {
    pub child: Child,
    pub lines: Receiver<String>,
    stderr: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Peer {
    pub(crate) fn spawn(mut cmd: Command) -> Peer {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn peer");
        let (tx, rx) = mpsc::channel();
        let out = child.stdout.take().unwrap();
        std::thread::spawn(move || {
            for l in BufReader::new(out).lines() {
                let Ok(l) = l else { break };
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let stderr = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        let err = child.stderr.take().unwrap();
        let sink = stderr.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines() {
                let Ok(l) = l else { break };
                let mut s = sink.lock().unwrap();
                s.push_str(&l);
                s.push('\n');
            }
        });
        Peer {
            child,
            lines: rx,
            stderr,
        }
    }

    /// Next stdout line, waiting at most `t`.
    pub(crate) fn line(&self, t: Duration) -> Option<String> {
        self.lines.recv_timeout(t).ok()
    }

    /// Read lines until `marker`; returns the JSON lines before it.
    pub(crate) fn until(&self, marker: &str, t: Duration) -> Vec<serde_json::Value> {
        let end = Instant::now() + t;
        let mut v = Vec::new();
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.line(left) {
                Some(l) if l == marker => return v,
                Some(l) if l.starts_with('{') => v.push(serde_json::from_str(&l).unwrap()),
                Some(_) => {}
                None => panic!(
                    "peer did not print {marker:?} in {t:?}; stderr:\n{}",
                    self.stderr()
                ),
            }
        }
    }

    pub(crate) fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A port no other test in this run uses (random base per process, then
/// consecutive).
pub(crate) fn unique_port() -> u16 {
    use std::sync::atomic::{AtomicU16, Ordering};
    static NEXT: AtomicU16 = AtomicU16::new(0);
    static BASE: OnceLock<u16> = OnceLock::new();
    let base = *BASE.get_or_init(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let mix = (t ^ std::process::id().wrapping_mul(2_654_435_761)) % 30_000;
        20_000 + mix as u16
    });
    base + NEXT.fetch_add(1, Ordering::Relaxed) % 1000
}

/// The udpm URL for a test port (ttl=0: this host only).
pub(crate) fn udpm_url(port: u16) -> String {
    format!("udpm://239.255.76.67:{port}?ttl=0&recv_buf_size=2097152")
}

/// Check that multicast loopback works on `url`: fail under CI with the fix,
/// else print a skip.
pub(crate) fn multicast_ok(url: &str) -> Option<()> {
    let probe = || -> Result<bool, String> {
        let mut lcm = Lcm::new(url).map_err(|e| e.to_string())?;
        lcm.subscribe("MULTICAST_PROBE")
            .map_err(|e| e.to_string())?;
        let end = Instant::now() + Duration::from_secs(2);
        while Instant::now() < end {
            lcm.publish("MULTICAST_PROBE", b"probe")
                .map_err(|e| e.to_string())?;
            if lcm
                .recv_timeout(Duration::from_millis(100))
                .map_err(|e| e.to_string())?
                .is_some()
            {
                return Ok(true);
            }
        }
        Ok(false)
    };
    let why = match probe() {
        Ok(true) => return Some(()),
        Ok(false) => "multicast loopback delivered nothing in 2 s".to_string(),
        Err(e) => e,
    };
    require_peer(
        None,
        &format!("working UDP multicast loopback ({why})"),
        "add a route, e.g. `ip route add 224.0.0.0/4 dev lo`",
    )
}

pub(crate) fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

pub(crate) fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}
