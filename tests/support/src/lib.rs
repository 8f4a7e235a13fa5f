//! Test-only helpers of the workspace: one rule, for every test, on what a missing peer means.
//!
//! Many tests talk to real peers: Debian's ROS 1, the official LCM tools, Python packages, a GPU
//! adapter, `lbt`. Whether a missing one fails the test or skips it is decided here, from the
//! environment variable `CI`:
//!
//! - `CI` unset, empty, `false`, `0`, `no` or `off` (any case): the test prints
//!   `skipped: <peer> missing: <how to install>` to stderr and returns;
//! - `CI` set to `true`, `1`, `yes` or `on`: a missing peer fails the test, with a message naming
//!   the peer and how to install it. Any other non-empty value counts as CI too (services set it
//!   to names such as `woodpecker`), so that a CI run never passes by skipping.
//!
//! ```ignore
//! let Some(py) = test_support::require_peer(find_python(), "python3 with `mcap`", "pip install mcap")
//! else {
//!     return;
//! };
//! ```

use std::ffi::OsStr;
use std::io::Write;

/// How to install peers that tests of several crates share.
pub mod install {
    /// A GPU adapter for wgpu: Mesa's lavapipe Vulkan device is enough.
    pub const GPU: &str = "apt-get install mesa-vulkan-drivers libvulkan1 (Mesa lavapipe; \
                           scripts/install-test-deps.sh)";
}

/// What a test does when a peer it needs is missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnMissing {
    /// Fail the test: we run under CI, where every peer must be installed.
    Fail,
    /// Print a visible skip line and let the test return.
    Skip,
}

/// The decision for a value of the `CI` variable (`None`: unset). Pure, so that it is tested
/// without touching the process environment.
pub fn on_missing(ci: Option<&OsStr>) -> OnMissing {
    let Some(value) = ci else {
        return OnMissing::Skip;
    };
    // A value that is not UTF-8 is not one of the "not CI" spellings either.
    let Some(value) = value.to_str() else {
        return OnMissing::Fail;
    };
    match value.trim().to_ascii_lowercase().as_str() {
        "" | "false" | "0" | "no" | "off" => OnMissing::Skip,
        _ => OnMissing::Fail,
    }
}

/// The decision for this process's `CI` variable.
pub fn on_missing_here() -> OnMissing {
    on_missing(std::env::var_os("CI").as_deref())
}

/// Whether this process runs under CI (missing peers are failures), see [`on_missing`].
pub fn in_ci() -> bool {
    on_missing_here() == OnMissing::Fail
}

/// Returns `found`; when it is `None` the peer is reported missing first (see
/// [`missing_peer`]), so callers write `let Some(p) = require_peer(..) else { return };`.
///
/// `peer` names what is missing, `install` says how to get it (a command or a script).
#[track_caller]
pub fn require_peer<T>(found: Option<T>, peer: &str, install: &str) -> Option<T> {
    if found.is_none() {
        missing_peer(peer, install);
    }
    found
}

/// Reports `peer` missing: panics under CI, otherwise prints the skip line to stderr and
/// returns (the caller then returns from the test).
#[track_caller]
pub fn missing_peer(peer: &str, install: &str) {
    // Written to the stderr handle rather than with eprintln!, so that libtest's output capture
    // does not hide it.
    report(on_missing_here(), peer, install, &mut std::io::stderr());
}

/// Acts on a decision: panic for [`OnMissing::Fail`], the skip line to `out` for
/// [`OnMissing::Skip`].
#[track_caller]
fn report(decision: OnMissing, peer: &str, install: &str, out: &mut dyn Write) {
    match decision {
        OnMissing::Fail => panic!("{}", fail_message(peer, install)),
        OnMissing::Skip => {
            let _ = writeln!(out, "{}", skip_line(peer, install));
        }
    }
}

fn fail_message(peer: &str, install: &str) -> String {
    format!(
        "required peer missing under CI: {peer}; install: {install} (or run with CI unset or \
         CI=false to skip)"
    )
}

fn skip_line(peer: &str, install: &str) -> String {
    let line = format!("skipped: {peer} missing: {install}");
    // libtest names each test's thread after the test.
    match std::thread::current().name() {
        Some(test) if test != "main" => format!("{line} [{test}]"),
        _ => line,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decide(value: Option<&str>) -> OnMissing {
        on_missing(value.map(OsStr::new))
    }

    #[test]
    fn ci_values_decide_fail_or_skip() {
        for v in [None, Some(""), Some("  "), Some("false"), Some("FALSE")] {
            assert_eq!(decide(v), OnMissing::Skip, "CI={v:?}");
        }
        for v in ["0", "no", "No", "off"] {
            assert_eq!(decide(Some(v)), OnMissing::Skip, "CI={v:?}");
        }
        for v in ["true", "True", "TRUE", "1", "yes", "YES", "on", " true\n"] {
            assert_eq!(decide(Some(v)), OnMissing::Fail, "CI={v:?}");
        }
        // Other non-empty values (a CI service's name) count as CI.
        assert_eq!(decide(Some("woodpecker")), OnMissing::Fail);
    }

    #[cfg(unix)]
    #[test]
    fn a_ci_value_that_is_not_utf8_counts_as_ci() {
        use std::os::unix::ffi::OsStrExt;
        assert_eq!(
            on_missing(Some(OsStr::from_bytes(b"\xff"))),
            OnMissing::Fail
        );
    }

    #[test]
    fn a_present_peer_is_returned_untouched() {
        assert_eq!(require_peer(Some(7), "seven", "none needed"), Some(7));
    }

    #[test]
    fn fail_panics_naming_the_peer_and_the_install() {
        let err = std::panic::catch_unwind(|| {
            report(
                OnMissing::Fail,
                "lbt",
                "apt-get install lbt",
                &mut Vec::new(),
            )
        })
        .expect_err("Fail panics");
        let msg = err
            .downcast_ref::<String>()
            .cloned()
            .expect("a formatted panic message");
        assert!(msg.contains("required peer missing under CI: lbt"), "{msg}");
        assert!(msg.contains("install: apt-get install lbt"), "{msg}");
    }

    #[test]
    fn skip_returns_and_the_line_names_peer_install_and_test() {
        let mut out = Vec::new();
        report(OnMissing::Skip, "lbt", "apt-get install lbt", &mut out);
        let line = String::from_utf8(out).expect("UTF-8");
        assert!(
            line.ends_with('\n') && line.lines().count() == 1,
            "{line:?}"
        );
        let line = line.trim_end();
        assert!(
            line.starts_with("skipped: lbt missing: apt-get install lbt"),
            "{line}"
        );
        assert!(
            line.ends_with("[tests::skip_returns_and_the_line_names_peer_install_and_test]"),
            "{line}"
        );
    }
}
