//! The live view (feature `live`): a WebSocket client on loopback — written here from RFC 6455
//! and the Foxglove WebSocket protocol, so the test shares no code with the server — connects
//! with the `foxglove.sdk.v1` subprotocol, sees every recording topic advertised with its schema,
//! subscribes, and receives each step's messages: the same typed messages the MCAP recording
//! holds (Foxglove's protobuf schemas, tinynav's JSON plan status).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use base64::Engine as _;
use foxglove::Decode as _;
use foxglove::messages as fox;
#[path = "common/demo_plan.rs"]
mod demo_plan;

use demo_plan::demo_plan;
use serde_json::Value;
use tinynav::robot::record::{Recorder, TOPICS};

struct Client {
    stream: BufReader<TcpStream>,
}

impl Client {
    fn connect(port: u16) -> Self {
        let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        write!(
            s,
            "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: \
             Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: \
             13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )
        .unwrap();
        let mut stream = BufReader::new(s);
        let mut head = String::new();
        loop {
            let mut line = String::new();
            stream.read_line(&mut line).unwrap();
            if line == "\r\n" || line.is_empty() {
                break;
            }
            head += &line;
        }
        assert!(head.starts_with("HTTP/1.1 101"), "handshake: {head}");
        assert!(
            head.to_ascii_lowercase()
                .contains("sec-websocket-protocol: foxglove.sdk.v1"),
            "subprotocol: {head}"
        );
        Self { stream }
    }

    /// The next data frame (opcode, payload); control frames are answered or passed over.
    fn frame(&mut self) -> (u8, Vec<u8>) {
        let (mut op, mut payload) = (None, Vec::new());
        loop {
            let mut h = [0u8; 2];
            self.stream.read_exact(&mut h).unwrap();
            let (fin, code) = (h[0] & 0x80 != 0, h[0] & 0x0f);
            assert_eq!(h[1] & 0x80, 0, "server frames are not masked");
            let len = match h[1] & 0x7f {
                126 => {
                    let mut b = [0u8; 2];
                    self.stream.read_exact(&mut b).unwrap();
                    u16::from_be_bytes(b) as usize
                }
                127 => {
                    let mut b = [0u8; 8];
                    self.stream.read_exact(&mut b).unwrap();
                    u64::from_be_bytes(b) as usize
                }
                n => n as usize,
            };
            let mut data = vec![0u8; len];
            self.stream.read_exact(&mut data).unwrap();
            match code {
                0x9 => self.send(0xA, &data), // ping → pong
                0xA => {}
                0x8 => panic!("the server closed the connection"),
                _ => {
                    if code != 0 {
                        op = Some(code);
                    }
                    payload.extend_from_slice(&data);
                    if fin {
                        return (op.expect("a data frame"), payload);
                    }
                }
            }
        }
    }

    fn send(&mut self, op: u8, data: &[u8]) {
        let mut f = vec![0x80 | op];
        match data.len() {
            n if n < 126 => f.push(0x80 | n as u8),
            n if n < 65536 => {
                f.push(0x80 | 126);
                f.extend_from_slice(&(n as u16).to_be_bytes());
            }
            n => {
                f.push(0x80 | 127);
                f.extend_from_slice(&(n as u64).to_be_bytes());
            }
        }
        let mask = [0x12u8, 0x34, 0x56, 0x78];
        f.extend_from_slice(&mask);
        f.extend(data.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
        self.stream.get_mut().write_all(&f).unwrap();
    }

    /// The next JSON text message with this `op`.
    fn text_op(&mut self, op: &str) -> Value {
        loop {
            let (code, data) = self.frame();
            if code == 0x1 {
                let v: Value = serde_json::from_slice(&data).unwrap();
                if v["op"] == op {
                    return v;
                }
            }
        }
    }
}

#[test]
fn a_client_on_loopback_sees_the_channels_and_receives_the_steps() {
    let mut rec: Recorder = Recorder::new().with_live("127.0.0.1:0").unwrap();
    let port = rec.live().unwrap().port();
    assert_ne!(port, 0);
    assert_eq!(rec.live().unwrap().url(), format!("ws://127.0.0.1:{port}"));
    let mut client = Client::connect(port);
    // Every recording topic advertised, with its schema.
    let adv = client.text_op("advertise");
    let channels = adv["channels"].as_array().unwrap();
    let mut ids = Vec::new();
    for (topic, schema) in TOPICS {
        let ch = channels
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not advertised: {adv}"));
        assert_eq!(ch["schemaName"], schema, "{topic}");
        let text = ch["schema"].as_str().unwrap();
        if schema.starts_with("foxglove.") {
            // Protobuf: the SDK's file descriptor set, base64 in the JSON advertisement.
            assert_eq!(ch["encoding"], "protobuf", "{topic}");
            assert_eq!(ch["schemaEncoding"], "protobuf", "{topic}");
            let fds = base64::engine::general_purpose::STANDARD
                .decode(text)
                .unwrap();
            assert!(!fds.is_empty(), "{topic}");
        } else {
            assert_eq!(ch["encoding"], "json", "{topic}");
            assert_eq!(ch["schemaEncoding"], "jsonschema", "{topic}");
            let s: Value = serde_json::from_str(text).unwrap();
            assert_eq!(s["title"], schema);
        }
        ids.push(ch["id"].as_u64().unwrap());
    }
    let subs: Vec<Value> = ids
        .iter()
        .enumerate()
        .map(|(k, id)| serde_json::json!({"id": k as u32 + 1, "channelId": id}))
        .collect();
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string();
    client.send(0x1, msg.as_bytes());

    // A real step: the CPU navigator's plan on a synthetic frame (stand-in encoder, shipped heads).
    let demo = demo_plan();
    let (grid, plan) = (demo.grid, &demo.plan);
    // The subscription reaches the server asynchronously: publish until the messages come.
    let step = |k: u64| demo.step(1_000_000_000 + k);
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut seen = std::collections::BTreeMap::<u32, Vec<u8>>::new();
        while seen.len() < TOPICS.len() {
            let (code, data) = client.frame();
            // Binary message data: op 1, subscription id, log time, payload.
            if code == 0x2 && data[0] == 1 {
                let sub = u32::from_le_bytes(data[1..5].try_into().unwrap());
                let t = u64::from_le_bytes(data[5..13].try_into().unwrap());
                assert!(t >= 1_000_000_000, "log time {t}");
                seen.entry(sub).or_insert_with(|| data[13..].to_vec());
            }
        }
        tx.send(seen).unwrap();
    });
    let mut k = 0;
    let seen = loop {
        rec.record(&step(k)).unwrap();
        k += 1;
        if let Ok(seen) = rx.recv_timeout(Duration::from_millis(200)) {
            break seen;
        }
        assert!(k < 150, "no messages after {k} steps");
    };
    reader.join().unwrap();
    // Each subscription got its topic's message.
    for (i, (topic, _)) in TOPICS.iter().enumerate() {
        let v = &seen[&(i as u32 + 1)][..];
        match *topic {
            "/camera/rgb" => assert_eq!(fox::CompressedImage::decode(v).unwrap().format, "jpeg"),
            "/camera/depth" => assert_eq!(fox::RawImage::decode(v).unwrap().encoding, "16UC1"),
            "/tinynav/occupancy" | "/tinynav/costmap" => {
                assert_eq!(fox::Grid::decode(v).unwrap().column_count, grid.rows)
            }
            "/tinynav/plan" => assert!(!fox::SceneUpdate::decode(v).unwrap().entities.is_empty()),
            "/tf" => assert_eq!(fox::FrameTransforms::decode(v).unwrap().transforms.len(), 2),
            _ => {
                let j: Value = serde_json::from_slice(v).unwrap();
                assert_eq!(j["fallback"], plan.fallback);
            }
        }
    }
    assert_eq!(rec.steps(), k as usize);
    assert!(rec.finish().unwrap().is_none(), "no file sink");
    assert!(
        Recorder::<std::io::Cursor<Vec<u8>>>::new()
            .with_live("127.0.0.1")
            .is_err()
    );
}
