//! `--foxglove [ADDR]`: a run watched live in Foxglove. The run's recording channels (scene,
//! robots, targets, forecasts with CP regions, plan, dispatches, events, log) are served over
//! the Foxglove WebSocket protocol by the foxglove SDK, with the same JSON schemas and messages
//! as `run.mcap`. Mission time is the server's clock (the `time` capability), so the app's
//! timeline shows mission seconds, as it does for the recording.
//!
//! The SDK's server listens on a loopback port of its own, behind [`Front`], which admits the
//! original protocol's clients (`foxglove.websocket.v1`: Lichtblick, `@foxglove/ws-protocol`,
//! older Foxglove Studio) as well as the SDK's (`foxglove.sdk.v1`, `foxglove.sdk.v1.1`).

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context as _, Result, bail};
use foxglove::websocket::Capability;
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer,
    WebSocketServerHandle,
};
use planner::record::LiveSink;

use super::ws_front::Front;

/// How long, at the end of a run, the front waits for its connections to pass on what the
/// SDK's server sent last.
const DRAIN: Duration = Duration::from_secs(5);

/// The host `--foxglove` binds to without an address: this machine only.
pub(crate) const DEFAULT_HOST: &str = "127.0.0.1";
/// The port `--foxglove` binds to without one (the Foxglove app's default connection).
pub(crate) const DEFAULT_PORT: u16 = 8765;

/// Splits `--foxglove`'s value into host and port: `HOST`, `HOST:PORT`, `:PORT` or `[V6]:PORT`
/// (port 0 picks a free one).
pub(crate) fn parse_addr(addr: &str) -> Result<(String, u16)> {
    let addr = addr.trim();
    let (host, port) = match addr.rsplit_once(':') {
        // A bare IPv6 address has colons but no port.
        Some((host, port)) if !host.contains(':') || host.ends_with(']') => {
            let port: u16 = port.parse().with_context(|| {
                format!("--foxglove {addr}: `{port}` is not a port number (0–65535)")
            })?;
            (host, port)
        }
        _ => (addr, DEFAULT_PORT),
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let host = if host.is_empty() { DEFAULT_HOST } else { host };
    if host.chars().any(char::is_whitespace) {
        bail!("--foxglove {addr}: the host `{host}` contains white space");
    }
    Ok((host.to_string(), port))
}

/// The live view of one run: a Foxglove WebSocket server and one raw channel per recording
/// topic. Given to the run's recorder ([`planner::record::Recorder::set_live`]); the server
/// stops when the recorder lets it go, at the end of the run.
pub(crate) struct LiveView {
    context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    front: Option<Front>,
    channels: HashMap<&'static str, Arc<RawChannel>>,
    /// The newest mission time broadcast as the server's clock, ns.
    clock: Option<u64>,
}

impl LiveView {
    /// Starts the server on `addr` (see [`parse_addr`]). Gives the view and the URL a client
    /// connects to.
    pub(crate) fn start(addr: &str, scene: &str) -> Result<(LiveView, String)> {
        let (host, port) = parse_addr(addr)?;
        let context = Context::new();
        let cannot =
            || format!("cannot serve the Foxglove live view on {host}:{port} (--foxglove)");
        let server = WebSocketServer::new()
            .name(format!("umbrella {scene}"))
            .bind("127.0.0.1", 0)
            .capabilities([Capability::Time])
            .context(&context)
            .start_blocking()
            .with_context(cannot)?;
        let backend = std::net::SocketAddr::from(([127, 0, 0, 1], server.port()));
        let front = match Front::bind(&host, port, backend) {
            Ok(front) => front,
            Err(e) => {
                server.stop().wait_blocking();
                return Err(e).with_context(cannot);
            }
        };
        let shown = if host.contains(':') {
            format!("[{host}]")
        } else {
            host.clone()
        };
        let url = format!("ws://{shown}:{}", front.port());
        let view = LiveView {
            context,
            server: Some(server),
            front: Some(front),
            channels: HashMap::new(),
            clock: None,
        };
        Ok((view, url))
    }
}

impl LiveSink for LiveView {
    fn channels(&mut self, channels: &[(&'static str, &'static str, String)]) {
        for (topic, schema_name, schema) in channels {
            let built = ChannelBuilder::new(*topic)
                .message_encoding("json")
                .schema(Schema::new(
                    *schema_name,
                    "jsonschema",
                    schema.as_bytes().to_vec(),
                ))
                .context(&self.context)
                .build_raw();
            match built {
                Ok(channel) => {
                    self.channels.insert(topic, channel);
                }
                // The run goes on without that channel; the recording still has it.
                Err(e) => eprintln!("note: live view: no channel {topic}: {e}"),
            }
        }
    }

    fn message(&mut self, topic: &'static str, log_time: u64, data: &[u8]) {
        if let Some(server) = &self.server
            && self.clock.is_none_or(|t| log_time > t)
        {
            server.broadcast_time(log_time);
            self.clock = Some(log_time);
        }
        if let Some(channel) = self.channels.get(topic)
            && channel.has_sinks()
        {
            channel.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time),
                },
            );
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            // Lets connected clients receive what was queued, then closes their connections.
            server.stop().wait_blocking();
        }
        if let Some(front) = self.front.take() {
            front.close(DRAIN);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_default_to_localhost_and_the_foxglove_port() {
        assert_eq!(parse_addr("").unwrap(), ("127.0.0.1".into(), 8765));
        assert_eq!(parse_addr("0.0.0.0").unwrap(), ("0.0.0.0".into(), 8765));
        assert_eq!(parse_addr(":0").unwrap(), ("127.0.0.1".into(), 0));
        assert_eq!(parse_addr("lab-pc:9000").unwrap(), ("lab-pc".into(), 9000));
        assert_eq!(parse_addr("[::1]:9000").unwrap(), ("::1".into(), 9000));
        assert_eq!(parse_addr("::1").unwrap(), ("::1".into(), 8765));
        let e = parse_addr("localhost:http").unwrap_err().to_string();
        assert!(e.contains("`http` is not a port number"), "{e}");
        assert!(parse_addr("localhost:70000").is_err());
    }
}
