//! LCM (Lightweight Communications and Marshalling) for UMBRELLA, in Rust.
//!
//! - [`types`]: Rust types generated at build time from `lcm/**/*.lcm` by
//!   `build.rs` (lcm-gen has no Rust backend), with fingerprints equal to
//!   lcm-gen's; [`codec`] is their runtime ([`LcmMessage`]).
//! - [`Lcm`]: publish/subscribe over UDP multicast (`udpm://`, wire
//!   compatible with the official library, fragmentation included) or
//!   in-process (`memq://`), polled from the caller's loop.
//! - [`packet`] and [`fragments`]: the datagram format and bounded
//!   reassembly, free of I/O.
//! - [`log`]: read and write lcm-logger event logs.
//! - [`channels`]: the protocol's channel names.
//! - [`fuzzing`]: never-panic entry points for property tests and `cargo fuzz`.
//! - [`link`]: [`LcmLink`], the planner's `Link` over LCM (mocap in, dispatches out, the task
//!   API, planner status), with a wall or mocap clock; [`mapping`]: which mocap body is which
//!   robot or target; [`replay`]: the same link fed by a log, for offline runs.

pub mod channels;
pub mod codec;
pub mod fragments;
pub mod fuzzing;
#[cfg(feature = "link")]
pub mod link;
pub mod log;
#[cfg(feature = "link")]
pub mod mapping;
pub mod packet;
#[cfg(feature = "link")]
pub mod replay;
pub mod transport;
pub mod url;

/// Generated LCM types, one module per LCM package (see `lcm/`): `umbrella`
/// (the planner's protocol), `optitrack` (Drake's OptiTrack driver) and
/// `umbrella_test` (conformance types used by the tests).
#[allow(
    clippy::unnecessary_cast,
    clippy::needless_borrow,
    clippy::identity_op,
    clippy::derivable_impls
)]
pub mod types {
    include!(concat!(env!("OUT_DIR"), "/lcm_types.rs"));

    /// The generated type with this LCM name (`umbrella.dispatch_t`).
    pub fn by_name(lcm_name: &str) -> Option<&'static crate::codec::TypeInfo> {
        ALL_TYPES.iter().find(|t| t.lcm_name == lcm_name)
    }

    /// The generated type with this fingerprint.
    pub fn by_fingerprint(fingerprint: u64) -> Option<&'static crate::codec::TypeInfo> {
        ALL_TYPES.iter().find(|t| t.fingerprint == fingerprint)
    }
}

pub use codec::{DecodeError, EncodeError, LcmMessage};
#[cfg(feature = "link")]
pub use link::{BridgeError, BridgeLink, Clock, LcmLink, LinkConfig};
pub use log::{LogError, LogEvent, LogReader, LogWriter, Resync};
#[cfg(feature = "link")]
pub use mapping::BodyMap;
#[cfg(feature = "link")]
pub use replay::{LogLink, replay_log};
pub use transport::{ChannelFilter, Lcm, LcmError, Message, Stats, Subscription};
pub use url::{DEFAULT_URL, ProviderUrl, UdpmConfig};

#[cfg(test)]
#[path = "../codegen/mod.rs"]
#[allow(dead_code)]
mod codegen;
