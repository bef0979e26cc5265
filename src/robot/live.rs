//! A live view of a run (feature `live`): the recording's topics ([`super::record::TOPICS`],
//! the same JSON messages in the same schemas) streamed to the Foxglove app while the run goes,
//! through the Foxglove SDK's WebSocket server. Open the app, "Open connection", the address
//! the run printed (`ws://127.0.0.1:8765` by default); `docs/ROBOT.md` has the layout.
//!
//! The server has a context of its own, so nothing else in the process logs to it; a step with no
//! client connected costs only the encoding of its messages.

use std::sync::Arc;

use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};

use super::record::{RecordStep, TOPICS, schema_bytes, step_messages};
use crate::error::{Error, Result};

fn live_err(reason: impl Into<String>) -> Error {
    Error::config("live view", reason)
}

/// A Foxglove WebSocket server streaming [`RecordStep`]s.
pub struct LiveView {
    server: Option<foxglove::WebSocketServerHandle>,
    channels: Vec<Arc<RawChannel>>,
    /// The context the channels log to and the server listens on (held as long as both).
    _context: Arc<Context>,
    host: String,
    port: u16,
    steps: usize,
}

/// `host:port` → its parts (port 0: the system picks one).
fn parse_addr(addr: &str) -> Result<(String, u16)> {
    let (host, port) = addr
        .rsplit_once(':')
        .ok_or_else(|| live_err(format!("{addr:?}: expected host:port, e.g. 127.0.0.1:8765")))?;
    let port = port
        .parse::<u16>()
        .map_err(|_| live_err(format!("{addr:?}: the port is not a number below 65536")))?;
    if host.is_empty() {
        return Err(live_err(format!("{addr:?}: no host")));
    }
    Ok((host.trim_matches(['[', ']']).to_string(), port))
}

impl LiveView {
    /// Starts the server on `addr` (`host:port`; port 0 picks a free one, [`LiveView::port`]
    /// says which) with every channel advertised.
    pub fn start(addr: &str) -> Result<Self> {
        let (host, port) = parse_addr(addr)?;
        let context = Context::new();
        let mut channels = Vec::with_capacity(TOPICS.len());
        for (topic, name) in TOPICS {
            let schema = Schema::new(name, "jsonschema", schema_bytes(name)?);
            let ch = ChannelBuilder::new(topic)
                .context(&context)
                .message_encoding("json")
                .schema(schema)
                .build_raw()
                .map_err(|e| live_err(format!("channel {topic}: {e}")))?;
            channels.push(ch);
        }
        let server = WebSocketServer::new()
            .name(concat!("tinynav ", env!("CARGO_PKG_VERSION")))
            .context(&context)
            .bind(host.clone(), port)
            .start_blocking()
            .map_err(|e| live_err(format!("{addr}: {e}")))?;
        let port = server.port();
        Ok(Self {
            server: Some(server),
            channels,
            _context: context,
            host,
            port,
            steps: 0,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// The address a Foxglove app connects to (`ws://host:port`).
    pub fn url(&self) -> String {
        if self.host.contains(':') {
            format!("ws://[{}]:{}", self.host, self.port)
        } else {
            format!("ws://{}:{}", self.host, self.port)
        }
    }

    /// Streams one step (checks its sizes as the recording does).
    pub fn publish(&mut self, s: &RecordStep<'_>) -> Result<()> {
        let meta = PartialMetadata {
            log_time: Some(s.time_ns),
        };
        for (k, v) in step_messages(s)? {
            let data = serde_json::to_vec(&v).map_err(|e| live_err(e.to_string()))?;
            self.channels[k].log_with_meta(&data, meta);
        }
        self.steps += 1;
        Ok(())
    }

    /// Steps streamed so far.
    pub fn steps(&self) -> usize {
        self.steps
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(s) = self.server.take() {
            // Closes the clients' connections; the server's threads end with the runtime.
            drop(s.stop());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_addr;

    #[test]
    fn addresses_parse_or_say_why() {
        assert_eq!(
            parse_addr("127.0.0.1:8765").unwrap(),
            ("127.0.0.1".into(), 8765)
        );
        assert_eq!(parse_addr("[::1]:0").unwrap(), ("::1".into(), 0));
        for bad in ["127.0.0.1", ":8765", "host:port", "h:70000"] {
            assert!(parse_addr(bad).is_err(), "{bad}");
        }
    }
}
