//! A live view of a run (feature `live`): the Foxglove SDK's WebSocket server as a sink of a
//! [`super::record::Recorder`]'s context, so the Foxglove app sees the recording's topics
//! ([`super::record::TOPICS`], the same typed messages) while the run goes. Open the app, "Open
//! connection", the address the run printed (`ws://127.0.0.1:8765` by default); `docs/ROBOT.md`
//! has the layout.
//!
//! The server listens on the recorder's own context, so nothing else in the process logs to it;
//! a step with no client connected (and no file) is not encoded at all.

use std::sync::Arc;

use foxglove::{Context, WebSocketServer};

use crate::error::{Error, Result};

fn live_err(reason: impl Into<String>) -> Error {
    Error::config("live view", reason)
}

/// A Foxglove WebSocket server on a recorder's context ([`super::record::Recorder::with_live`]).
pub struct LiveView {
    server: Option<foxglove::WebSocketServerHandle>,
    host: String,
    port: u16,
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
    /// says which), serving `context`'s channels.
    pub(crate) fn start(context: &Arc<Context>, addr: &str) -> Result<Self> {
        let (host, port) = parse_addr(addr)?;
        let server = WebSocketServer::new()
            .name(concat!("tinynav ", env!("CARGO_PKG_VERSION")))
            .context(context)
            .bind(host.clone(), port)
            .start_blocking()
            .map_err(|e| live_err(format!("{addr}: {e}")))?;
        let port = server.port();
        Ok(Self {
            server: Some(server),
            host,
            port,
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
