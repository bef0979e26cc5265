//! tinynav's bag reader on the MCAP project's own reader-conformance inputs (feature `mcap`):
//! the 208 variants of foxglove/mcap's `tests/conformance/data` that a writer can make
//! (chunked or not, with or without message/chunk/attachment/metadata indexes, statistics,
//! repeated schemas and channels, summary offsets), regenerated from their JSON specs byte for
//! byte as the official files (`tools/make_mcap_conformance.py --check`, SHA-256 of each LFS
//! pointer). Each must yield exactly the messages its spec lists; damaged copies of each —
//! truncated, a byte flipped, the footer zeroed — must never panic, never yield a message the
//! file does not hold where a CRC covers it, and must say what was skipped when messages are
//! missing.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde_json::Value;
use tinynav::robot::replay::{Bag, BagMessage};

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/mcap_conformance"
);

/// A message as the spec lists it (topic, schema and encoding resolved through its channel).
type Expected = (String, String, String, u64, u64, u32, Vec<u8>);

fn key(m: &BagMessage) -> Expected {
    (
        m.topic.clone(),
        m.schema.clone(),
        m.encoding.clone(),
        m.log_time,
        m.publish_time,
        m.sequence,
        m.data.clone(),
    )
}

fn num(v: &Value) -> u64 {
    v.as_str().expect("a number as a string").parse().unwrap()
}

fn bytes(v: &Value) -> Vec<u8> {
    v.as_array().unwrap().iter().map(|b| num(b) as u8).collect()
}

struct Case {
    path: PathBuf,
    features: Vec<String>,
    /// Every message of the spec, sorted.
    messages: Vec<Expected>,
    /// Topics of every channel the spec declares.
    channels: Vec<String>,
}

impl Case {
    fn chunked(&self) -> bool {
        self.features.iter().any(|f| f == "ch")
    }
}

fn cases() -> Vec<Case> {
    let official: Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(DIR).join("official.json")).unwrap(),
    )
    .unwrap();
    let files = official["files"].as_object().unwrap();
    assert_eq!(files.len(), 208, "the committed conformance set");
    files
        .keys()
        .map(|rel| {
            let path = Path::new(DIR).join(rel);
            let spec: Value = serde_json::from_str(
                &std::fs::read_to_string(path.with_extension("json")).unwrap(),
            )
            .unwrap();
            let features = spec["meta"]["variant"]["features"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| f.as_str().unwrap().to_string())
                .collect();
            let (mut schemas, mut channels) = (HashMap::new(), BTreeMap::new());
            let mut messages = Vec::new();
            for r in spec["records"].as_array().unwrap() {
                let f: HashMap<&str, &Value> = r["fields"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|kv| (kv[0].as_str().unwrap(), &kv[1]))
                    .collect();
                match r["type"].as_str().unwrap() {
                    "Schema" => {
                        schemas.insert(num(f["id"]), f["name"].as_str().unwrap().to_string());
                    }
                    "Channel" => {
                        let schema = schemas
                            .get(&num(f["schema_id"]))
                            .cloned()
                            .unwrap_or_default();
                        channels.insert(
                            num(f["id"]),
                            (
                                f["topic"].as_str().unwrap().to_string(),
                                schema,
                                f["message_encoding"].as_str().unwrap().to_string(),
                            ),
                        );
                    }
                    "Message" => {
                        let (topic, schema, enc) = channels[&num(f["channel_id"])].clone();
                        messages.push((
                            topic,
                            schema,
                            enc,
                            num(f["log_time"]),
                            num(f["publish_time"]),
                            num(f["sequence"]) as u32,
                            bytes(f["data"]),
                        ));
                    }
                    _ => {}
                }
            }
            messages.sort();
            let mut topics: Vec<String> = channels.values().map(|c| c.0.clone()).collect();
            topics.sort();
            topics.dedup();
            Case {
                path,
                features,
                messages,
                channels: topics,
            }
        })
        .collect()
}

fn sorted(mut v: Vec<Expected>) -> Vec<Expected> {
    v.sort();
    v
}

#[test]
fn every_conformance_file_yields_the_messages_its_spec_lists() {
    let cases = cases();
    let mut with_messages = 0;
    for c in &cases {
        let name = c.path.display();
        let bag = Bag::open(&c.path).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (msgs, skipped) = bag.messages().unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(skipped.is_empty(), "{name}: skipped {skipped:?}");
        assert_eq!(
            sorted(msgs.iter().map(key).collect()),
            c.messages,
            "{name}: messages"
        );
        // Topics: from the summary, every channel; from a scan, the channels with messages.
        let (topics, damage) = bag.topics_and_damage();
        assert!(damage.is_empty(), "{name}: {damage:?}");
        for t in &topics {
            assert!(c.channels.contains(&t.topic), "{name}: topic {}", t.topic);
        }
        for m in &c.messages {
            assert!(
                topics.iter().any(|t| t.topic == m.0),
                "{name}: no topic {}",
                m.0
            );
        }
        with_messages += !c.messages.is_empty() as usize;
    }
    println!(
        "{} conformance files read as their specs list ({with_messages} with messages)",
        cases.len()
    );
}

/// Writes `bytes` to a fresh file and reads it; `None` when the reader refused it (typed).
fn read_damaged(path: &Path, bytes: &[u8]) -> Option<(Vec<Expected>, usize)> {
    std::fs::write(path, bytes).unwrap();
    let bag = Bag::open(path).ok()?;
    // Neither call may panic; both answer or refuse with a typed error.
    let _ = bag.topics_and_damage();
    let (msgs, skipped) = bag.messages().ok()?;
    Some((msgs.iter().map(key).collect(), skipped.len()))
}

/// `got` is a sub-multiset of `want` (both sorted).
fn within(got: &[Expected], want: &[Expected]) -> bool {
    let mut i = 0;
    for g in got {
        while i < want.len() && &want[i] < g {
            i += 1;
        }
        if i == want.len() || &want[i] != g {
            return false;
        }
        i += 1;
    }
    true
}

#[test]
fn damaged_conformance_files_never_panic_nor_lose_messages_silently() {
    let dir = std::env::temp_dir().join(format!("tinynav-conformance-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tmp = dir.join("damaged.mcap");
    let (mut copies, mut refused, mut short_reported, mut flips_caught) = (0, 0, 0, 0);
    for c in cases() {
        let name = c.path.display().to_string();
        let good = std::fs::read(&c.path).unwrap();
        let n = good.len();
        // Truncations: every prefix length on a grid of ~24 points.
        for cut in (0..n).step_by(n.div_ceil(24).max(1)) {
            copies += 1;
            let Some((got, skipped)) = read_damaged(&tmp, &good[..cut]) else {
                refused += 1;
                continue;
            };
            let got = sorted(got);
            assert!(
                within(&got, &c.messages),
                "{name} cut at {cut}: a message not in the file"
            );
            if got.len() < c.messages.len() {
                assert!(
                    skipped > 0,
                    "{name} cut at {cut}: messages missing, nothing reported"
                );
                short_reported += 1;
            }
        }
        // One byte flipped, at 16 places through the file.
        for k in 0..16 {
            let at = 8 + (n - 16) * k / 16;
            let mut bad = good.clone();
            bad[at] ^= 0x5a;
            copies += 1;
            let Some((got, skipped)) = read_damaged(&tmp, &bad) else {
                refused += 1;
                continue;
            };
            let got = sorted(got);
            if c.chunked() {
                // Every message lies in a chunk whose CRC is checked before it is used.
                assert!(
                    within(&got, &c.messages),
                    "{name} flipped at {at}: a wrong message"
                );
                if got.len() < c.messages.len() {
                    assert!(
                        skipped > 0,
                        "{name} flipped at {at}: messages lost silently"
                    );
                    flips_caught += 1;
                }
            }
        }
        // The footer zeroed: the summary is gone, the data section is read linearly.
        if n > 8 + 28 {
            let mut bad = good.clone();
            bad[n - 8 - 20..n - 8].fill(0);
            copies += 1;
            match read_damaged(&tmp, &bad) {
                Some((got, _)) => {
                    assert_eq!(sorted(got), c.messages, "{name} footer zeroed: messages")
                }
                None => refused += 1,
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "{copies} damaged copies read: {refused} refused with a typed error, {short_reported} \
         truncations reported as such, {flips_caught} flipped chunks skipped with a reason"
    );
    assert!(copies > 5000);
}
