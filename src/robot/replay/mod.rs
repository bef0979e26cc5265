//! Reading ROS 2 bags (MCAP, as rosbag2 writes them): RGB and depth paired by stamp, the
//! odometry nearest each pair, the camera from `CameraInfo`. Every problem with a message — a
//! corrupt chunk, an unknown encoding, a frame with no partner within the tolerance — is reported
//! as a [`Skipped`] event and the replay goes on; nothing in a bag can make it panic or hang.
//!
//! Messages are read chunk by chunk through the summary's chunk index when the file has one (so a
//! corrupt chunk costs only its own messages), else linearly up to the first unreadable record.

use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use super::msgs::{CameraInfo, CompressedImage, Image, MsgType, Odometry, Time};
use crate::error::{Error, Result};

mod reader;
use reader::*;

fn bag_err(what: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Bag {
        what: what.into(),
        reason: reason.into(),
    }
}

/// What to read from a bag.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayConfig {
    /// Colour topic (`sensor_msgs/msg/Image` or `CompressedImage`).
    pub rgb_topic: String,
    /// Depth topic (`sensor_msgs/msg/Image`, 16UC1 mm or 32FC1 m), registered to the colour
    /// camera (same size and intrinsics).
    pub depth_topic: String,
    /// Odometry topic (`nav_msgs/msg/Odometry`); `None` = no pose (goal in the robot frame).
    pub odom_topic: Option<String>,
    /// RGB and depth whose header stamps differ by more than this (ns) are not a pair.
    pub tolerance_ns: i64,
    /// A frame whose nearest odometry is farther than this (ns) is skipped.
    pub odom_tolerance_ns: i64,
    /// Unpaired messages kept waiting per topic before the oldest is dropped (bounds memory).
    pub max_pending: usize,
    /// Stop reading once this many frames have been handed out (`None`: the whole bag): the rest
    /// of the bag is neither decoded nor counted.
    pub max_frames: Option<usize>,
}

impl ReplayConfig {
    /// Topics with the default tolerances (20 ms pairing, 200 ms odometry, 64 pending).
    pub fn new(rgb_topic: impl Into<String>, depth_topic: impl Into<String>) -> Self {
        Self {
            rgb_topic: rgb_topic.into(),
            depth_topic: depth_topic.into(),
            odom_topic: None,
            tolerance_ns: 20_000_000,
            odom_tolerance_ns: 200_000_000,
            max_pending: 64,
            max_frames: None,
        }
    }

    fn validate(&self) -> Result<()> {
        if self.tolerance_ns < 0 || self.odom_tolerance_ns < 0 {
            return Err(Error::config("replay tolerance", "must be ≥ 0"));
        }
        if self.max_pending == 0 {
            return Err(Error::config("replay max_pending", "must be ≥ 1"));
        }
        if self.rgb_topic == self.depth_topic {
            return Err(Error::config(
                "replay topics",
                "the RGB and depth topics must differ",
            ));
        }
        Ok(())
    }
}

/// One paired frame.
#[derive(Clone, Debug, PartialEq)]
pub struct BagFrame {
    /// Index among the paired frames (0-based).
    pub index: usize,
    /// The RGB header stamp.
    pub stamp: Time,
    /// The depth header stamp.
    pub depth_stamp: Time,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// `H × W × 3` RGB.
    pub rgb: Vec<u8>,
    /// `H × W` depth (m; 0 or non-finite = no reading).
    pub depth: Vec<f32>,
    /// The odometry nearest the RGB stamp (when an odometry topic is read).
    pub odom: Option<Odometry>,
}

/// A message or frame the replay could not use, and why.
#[derive(Clone, Debug, PartialEq)]
pub struct Skipped {
    /// The topic (or `"bag"` for a chunk or record).
    pub topic: String,
    /// The header stamp, when it could be read.
    pub stamp: Option<Time>,
    /// Why.
    pub reason: String,
}

/// What [`Bag::replay`] hands its callback.
#[derive(Debug)]
pub enum ReplayEvent {
    /// A paired, decoded frame.
    Frame(Box<BagFrame>),
    /// Something skipped.
    Skipped(Skipped),
}

/// Counts at the end of a replay.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ReplayStats {
    /// Messages read on the RGB, depth and odometry topics.
    pub messages: usize,
    /// Frames handed on.
    pub frames: usize,
    /// Skip events.
    pub skipped: usize,
    /// Depth images that never found an RGB partner.
    pub unpaired_depth: usize,
}

/// A topic of the bag.
#[derive(Clone, Debug, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/Image`), empty without one.
    pub schema: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Messages (from the summary's statistics; `None` without them).
    pub messages: Option<u64>,
}

/// A memory-mapped MCAP file.
pub struct Bag {
    map: memmap2::Mmap,
    summary: Option<mcap::Summary>,
    /// Why a summary the footer points at is not used (its CRC does not match): reported with
    /// every read, which then goes through the data section.
    summary_damage: Option<String>,
    path: String,
}

/// One message as the bag stores it, with its channel's topic, schema name and encoding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BagMessage {
    /// The channel's topic.
    pub topic: String,
    /// The channel's schema name (empty without a schema).
    pub schema: String,
    /// The channel's message encoding (`cdr` for ROS 2).
    pub encoding: String,
    /// Log time (ns).
    pub log_time: u64,
    /// Publish time (ns).
    pub publish_time: u64,
    /// The publisher's sequence number.
    pub sequence: u32,
    /// The serialised message.
    pub data: Vec<u8>,
}

/// A message in flight inside the reader.
type Raw = BagMessage;

/// Why the summary the footer points at fails its CRC, if it does (`None` too without a footer,
/// a summary or a CRC: the summary reader then decides). The CRC covers the summary through the
/// footer's `summary_offset_start` field, i.e. all but the footer's CRC and the end magic.
fn summary_crc_mismatch(map: &[u8]) -> Option<String> {
    let footer = mcap::read::footer(map).ok()?;
    let (start, crc) = (footer.summary_start, footer.summary_crc);
    let end = map.len().checked_sub(mcap::MAGIC.len() + 4)?;
    if start == 0 || crc == 0 || start >= end as u64 {
        return None;
    }
    let got = crc32fast::hash(&map[start as usize..end]);
    (got != crc).then(|| {
        format!(
            "the summary (offset {start}) fails its CRC ({got:#010x}, footer says {crc:#010x}): \
             it is not used, the data section is read instead"
        )
    })
}

impl Bag {
    /// Opens (maps) a bag — an `.mcap` file, or a rosbag2 folder holding one (the file its
    /// `metadata.yaml` names, which also says when the storage is not MCAP or the file is
    /// compressed whole) — and reads its summary if it has a readable one.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let p = path.as_ref();
        if p.is_dir() {
            if let Some(meta) = Rosbag2Metadata::read(p)? {
                return meta.open(p);
            }
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| Error::Io {
                    path: p.display().to_string(),
                    source: e,
                })?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .collect();
            files.sort();
            if let Some(z) = files.iter().find(|f| {
                let n = f.to_string_lossy();
                n.ends_with(".mcap.zstd") || n.ends_with(".mcap.zst")
            }) {
                return Err(bag_err(
                    p.display().to_string(),
                    format!(
                        "{} is compressed whole (rosbag2 FILE compression): decompress it first \
                         (e.g. `zstd -d`)",
                        z.display()
                    ),
                ));
            }
            files.retain(|f| f.extension().is_some_and(|x| x == "mcap"));
            return match files.as_slice() {
                [one] => Self::open(one),
                [] => Err(bag_err(
                    p.display().to_string(),
                    "a folder without an .mcap file or metadata.yaml (tinynav reads rosbag2's MCAP \
                     storage)",
                )),
                many => Err(bag_err(
                    p.display().to_string(),
                    format!("{} .mcap files (a split bag): pass one of them", many.len()),
                )),
            };
        }
        let file = crate::error::open_regular(p)?;
        // SAFETY: the map is read-only and private; a bag truncated underneath us is the same
        // hazard as for any mapped file, accepted as the weights loader does.
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::Io {
            path: p.display().to_string(),
            source: e,
        })?;
        let path = p.display().to_string();
        if map.len() < 8 || &map[..8] != mcap::MAGIC {
            return Err(bag_err(path, "not an MCAP file (no magic at the start)"));
        }
        // A summary whose CRC fails could point the reader anywhere or rename channels: it is
        // not used (the data section is read linearly, its chunks' own CRCs still checked).
        let summary_damage = summary_crc_mismatch(&map);
        let summary = if summary_damage.is_some() {
            None
        } else {
            catch_unwind(AssertUnwindSafe(|| mcap::Summary::read(&map)))
                .ok()
                .and_then(|r| r.ok())
                .flatten()
        };
        Ok(Self {
            map,
            summary,
            summary_damage,
            path,
        })
    }

    /// True when the file has a readable summary (chunk index): a corrupt chunk then costs only
    /// its own messages.
    pub fn is_indexed(&self) -> bool {
        self.summary
            .as_ref()
            .is_some_and(|s| !s.chunk_indexes.is_empty())
    }

    /// The topics, from the summary (or a scan of the file without one).
    pub fn topics(&self) -> Vec<TopicInfo> {
        self.topics_and_damage().0
    }

    /// [`Bag::topics`] and, when the file had to be scanned, why the scan stopped early (a bag
    /// cut short, a damaged chunk): a topic missing from the list may only be beyond the damage.
    pub fn topics_and_damage(&self) -> (Vec<TopicInfo>, Vec<String>) {
        let mut out: Vec<TopicInfo> = Vec::new();
        let mut damage = Vec::new();
        if let Some(s) = &self.summary
            && !s.channels.is_empty()
        {
            for c in s.channels.values() {
                let messages = s
                    .stats
                    .as_ref()
                    .map(|st| st.channel_message_counts.get(&c.id).copied().unwrap_or(0));
                out.push(TopicInfo {
                    topic: c.topic.clone(),
                    schema: c
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    message_encoding: c.message_encoding.clone(),
                    messages,
                });
            }
        } else {
            let _ = self.for_each_message_reporting(
                &mut |m| {
                    if let Some(t) = out.iter_mut().find(|t| t.topic == m.topic) {
                        *t.messages.get_or_insert(0) += 1;
                    } else {
                        out.push(TopicInfo {
                            topic: m.topic.clone(),
                            schema: m.schema.clone(),
                            message_encoding: m.encoding.clone(),
                            messages: Some(1),
                        });
                    }
                    Ok(true)
                },
                &mut |sk| {
                    damage.push(sk.reason);
                    Ok(())
                },
            );
        }
        out.sort_by(|a, b| a.topic.cmp(&b.topic));
        (out, damage)
    }

    /// The first `CameraInfo` on `topic` that decodes, if any (see
    /// [`Bag::camera_info_reporting`]).
    pub fn camera_info(&self, topic: &str) -> Result<Option<CameraInfo>> {
        Ok(self.camera_info_reporting(topic)?.0)
    }

    /// The first `CameraInfo` on `topic` that decodes, and every message skipped before it (a
    /// bad one does not stop the search; each is reported with the topic and its reason). A
    /// topic whose schema is not CameraInfo is an error naming it.
    pub fn camera_info_reporting(&self, topic: &str) -> Result<(Option<CameraInfo>, Vec<Skipped>)> {
        let mut found = None;
        let mut err = None;
        let mut skipped = Vec::new();
        self.for_each_message(&mut |m| {
            if m.topic != topic {
                return Ok(true);
            }
            if MsgType::from_schema(&m.schema) != Some(MsgType::CameraInfo) {
                err = Some(bag_err(
                    topic,
                    format!("schema {:?} is not sensor_msgs/msg/CameraInfo", m.schema),
                ));
                return Ok(false);
            }
            match CameraInfo::decode(&m.data) {
                Ok(ci) => {
                    found = Some(ci);
                    Ok(false)
                }
                Err(e) => {
                    skipped.push(Skipped {
                        topic: topic.to_string(),
                        stamp: None,
                        reason: format!("CameraInfo skipped: {e}"),
                    });
                    Ok(true)
                }
            }
        })?;
        match err {
            Some(e) => Err(e),
            None => Ok((found, skipped)),
        }
    }

    /// Calls `f` with every message in log-time order of chunks; `f` returns `false` to stop.
    /// Unreadable chunks and records are reported through `skip` and passed over.
    fn for_each_message_reporting(
        &self,
        f: &mut dyn FnMut(Raw) -> Result<bool>,
        skip: &mut dyn FnMut(Skipped) -> Result<()>,
    ) -> Result<()> {
        let bag_skip = |reason: String| Skipped {
            topic: "bag".into(),
            stamp: None,
            reason,
        };
        if let Some(d) = &self.summary_damage {
            skip(bag_skip(d.clone()))?;
        }
        if let Some(s) = &self.summary
            && !s.chunk_indexes.is_empty()
        {
            let mut channels = Channels::default();
            for c in s.channels.values() {
                channels.by_id.insert(
                    c.id,
                    (
                        c.topic.clone(),
                        c.schema
                            .as_ref()
                            .map(|s| s.name.clone())
                            .unwrap_or_default(),
                        c.message_encoding.clone(),
                    ),
                );
            }
            let mut chunks: Vec<_> = s.chunk_indexes.iter().collect();
            chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
            for c in chunks {
                let range = c
                    .chunk_start_offset
                    .checked_add(c.chunk_length)
                    .filter(|&end| end <= self.map.len() as u64)
                    .map(|end| c.chunk_start_offset as usize..end as usize);
                let Some(range) = range else {
                    skip(bag_skip(format!(
                        "chunk index at offset {} (length {}) points outside the file",
                        c.chunk_start_offset, c.chunk_length
                    )))?;
                    continue;
                };
                // The index must point at a chunk record: another opcode there (damage) would be
                // passed over as an unknown record, its messages lost without a word.
                if self.map.get(range.start) != Some(&0x06) {
                    skip(bag_skip(format!(
                        "chunk index at offset {} points at a record that is not a chunk; its \
                         messages are skipped",
                        c.chunk_start_offset
                    )))?;
                    continue;
                }
                // A chunk is one compressed unit with one CRC, checked before any of its messages
                // is used: a damaged chunk is skipped whole.
                let mut msgs = Vec::new();
                let res = read_records(&self.map[range], false, &mut channels, &mut |m| {
                    msgs.push(m);
                    Ok(true)
                });
                if let Err(e) = res {
                    skip(bag_skip(format!(
                        "chunk at offset {} (messages from {} ns): {e}; its messages are skipped",
                        c.chunk_start_offset, c.message_start_time
                    )))?;
                    continue;
                }
                for m in msgs {
                    if !f(m)? {
                        return Ok(());
                    }
                }
            }
            return Ok(());
        }
        // No index (a bag cut short, or written without one): read linearly until the first
        // record that cannot be read.
        let mut channels = Channels::default();
        let mut stopped = false;
        let res = read_records(&self.map, true, &mut channels, &mut |m| {
            let go = f(m)?;
            stopped = !go;
            Ok(go)
        });
        match res {
            Ok(()) => Ok(()),
            Err(ReadError::Callback(e)) => Err(e),
            Err(ReadError::Bag(e)) if !stopped => skip(bag_skip(format!(
                "{e}; the file has no usable index, so the rest of it is not read"
            ))),
            Err(ReadError::Bag(_)) => Ok(()),
        }
    }

    /// Every message the bag yields — through the chunk index where the summary has one
    /// (chunks in log-time order, each chunk's messages in file order), else in file order up
    /// to the first unreadable record — and what was skipped on the way (a damaged chunk, a
    /// file cut short). Damage never yields a wrong message where the file has CRCs: a chunk
    /// is used only after its CRC is checked.
    pub fn messages(&self) -> Result<(Vec<BagMessage>, Vec<Skipped>)> {
        let (mut out, mut skipped) = (Vec::new(), Vec::new());
        self.for_each_message_reporting(
            &mut |m| {
                out.push(m);
                Ok(true)
            },
            &mut |sk| {
                skipped.push(sk);
                Ok(())
            },
        )?;
        Ok((out, skipped))
    }

    fn for_each_message(&self, f: &mut dyn FnMut(Raw) -> Result<bool>) -> Result<()> {
        self.for_each_message_reporting(f, &mut |_| Ok(()))
    }

    /// Replays the bag: pairs RGB and depth by header stamp (nearest within
    /// [`ReplayConfig::tolerance_ns`], each depth used once), attaches the nearest odometry and
    /// hands `on_event` every frame and every skipped message, in order.
    pub fn replay(
        &self,
        cfg: &ReplayConfig,
        mut on_event: impl FnMut(ReplayEvent) -> Result<()>,
    ) -> Result<ReplayStats> {
        cfg.validate()?;
        let (topics, damage) = self.topics_and_damage();
        for (t, what) in [(&cfg.rgb_topic, "RGB"), (&cfg.depth_topic, "depth")]
            .into_iter()
            .chain(cfg.odom_topic.as_ref().map(|t| (t, "odometry")))
        {
            if !topics.iter().any(|x| &x.topic == t) {
                let have: Vec<&str> = topics.iter().map(|x| x.topic.as_str()).collect();
                // Damage first: the topic may well be in the part that could not be read.
                let reason = match damage.first() {
                    Some(d) => format!(
                        "damaged: {d} — no {what} message on {t:?} before the damage (readable \
                         topics: {have:?})"
                    ),
                    None => format!("no {what} topic {t:?}; the bag has {have:?}"),
                };
                return Err(bag_err(&self.path, reason));
            }
        }
        let mut st = ReplayStats::default();
        let mut pairing = Pairing {
            cfg,
            rgb: VecDeque::new(),
            depth: VecDeque::new(),
            odom: VecDeque::new(),
            next_index: 0,
            unpaired: 0,
        };
        let (mut skipped, mut messages) = (0, 0);
        let frames = std::cell::Cell::new(0usize);
        let limit = cfg.max_frames.unwrap_or(usize::MAX);
        // Once `limit` frames are out nothing more is handed out, and reading stops.
        let mut emit = |e: ReplayEvent| -> Result<()> {
            if frames.get() >= limit {
                return Ok(());
            }
            match &e {
                ReplayEvent::Frame(_) => frames.set(frames.get() + 1),
                ReplayEvent::Skipped(_) => skipped += 1,
            }
            on_event(e)
        };
        // Chunk-level skips are reported in order with the messages around them.
        let pending = std::cell::RefCell::new(Vec::new());
        self.for_each_message_reporting(
            &mut |m| {
                if frames.get() >= limit {
                    return Ok(false);
                }
                let is_rgb = m.topic == cfg.rgb_topic;
                let is_depth = m.topic == cfg.depth_topic;
                let is_odom = cfg.odom_topic.as_deref() == Some(m.topic.as_str());
                if !(is_rgb || is_depth || is_odom) {
                    return Ok(true);
                }
                messages += 1;
                for s in pending.borrow_mut().drain(..) {
                    emit(ReplayEvent::Skipped(s))?;
                }
                pairing.push(m, is_rgb, is_depth, &mut emit)?;
                Ok(frames.get() < limit)
            },
            &mut |s| {
                pending.borrow_mut().push(s);
                Ok(())
            },
        )?;
        if frames.get() < limit {
            for s in pending.into_inner() {
                emit(ReplayEvent::Skipped(s))?;
            }
            pairing.drain(true, &mut emit)?;
        }
        st.frames = frames.get();
        st.skipped = skipped;
        st.messages = messages;
        st.unpaired_depth = pairing.unpaired + pairing.depth.len();
        Ok(st)
    }
}
/// An RGB or depth message waiting for its partner.
struct Waiting {
    stamp: i64,
    raw: Raw,
}

struct Pairing<'c> {
    cfg: &'c ReplayConfig,
    rgb: VecDeque<Waiting>,
    depth: VecDeque<Waiting>,
    odom: VecDeque<(i64, Odometry)>,
    next_index: usize,
    /// Depth images dropped without a partner.
    unpaired: usize,
}

impl Pairing<'_> {
    fn push(
        &mut self,
        m: Raw,
        is_rgb: bool,
        is_depth: bool,
        emit: &mut dyn FnMut(ReplayEvent) -> Result<()>,
    ) -> Result<()> {
        let skip = |topic: &str, stamp: Option<Time>, reason: String| {
            ReplayEvent::Skipped(Skipped {
                topic: topic.to_string(),
                stamp,
                reason,
            })
        };
        if m.encoding != "cdr" {
            return emit(skip(
                &m.topic,
                None,
                format!(
                    "message encoding {:?}: only cdr (ROS 2) is read",
                    m.encoding
                ),
            ));
        }
        let kind = MsgType::from_schema(&m.schema);
        if !is_rgb && !is_depth {
            if kind != Some(MsgType::Odometry) {
                return emit(skip(
                    &m.topic,
                    None,
                    format!("schema {:?} is not nav_msgs/msg/Odometry", m.schema),
                ));
            }
            match Odometry::decode(&m.data) {
                Ok(o) => {
                    self.odom.push_back((o.header.stamp.as_nanos(), o));
                    if self.odom.len() > 4096 {
                        self.odom.pop_front();
                    }
                }
                Err(e) => emit(skip(&m.topic, None, e.to_string()))?,
            }
            return self.drain(false, emit);
        }
        let ok_kind = if is_rgb {
            matches!(kind, Some(MsgType::Image | MsgType::CompressedImage))
        } else {
            kind == Some(MsgType::Image)
        };
        if !ok_kind {
            let want = if is_rgb {
                "sensor_msgs/msg/Image or CompressedImage"
            } else {
                "sensor_msgs/msg/Image"
            };
            return emit(skip(
                &m.topic,
                None,
                format!("schema {:?} is not {want}", m.schema),
            ));
        }
        // Image and CompressedImage both start with the header.
        let stamp = match super::cdr::Reader::new(&m.data).and_then(|mut r| {
            let sec = r.i32()?;
            let nanosec = r.u32()?;
            Ok(Time { sec, nanosec })
        }) {
            Ok(t) => t,
            Err(e) => return emit(skip(&m.topic, None, e.to_string())),
        };
        let w = Waiting {
            stamp: stamp.as_nanos(),
            raw: m,
        };
        let q = if is_rgb {
            &mut self.rgb
        } else {
            &mut self.depth
        };
        q.push_back(w);
        // Out-of-order stamps within a topic are rare; keep each queue sorted anyway.
        q.make_contiguous().sort_by_key(|w| w.stamp);
        if self.depth.len() > self.cfg.max_pending {
            self.depth.pop_front();
            self.unpaired += 1;
        }
        self.drain(false, emit)
    }

    /// Pairs every RGB whose window has closed (a depth later than its stamp + tolerance has
    /// arrived, or the bag ended).
    fn drain(&mut self, end: bool, emit: &mut dyn FnMut(ReplayEvent) -> Result<()>) -> Result<()> {
        let tol = self.cfg.tolerance_ns;
        while let Some(r) = self.rgb.front() {
            let t = r.stamp;
            while self.depth.front().is_some_and(|d| d.stamp < t - tol) {
                self.depth.pop_front();
                self.unpaired += 1;
            }
            let closed = end || self.depth.back().is_some_and(|d| d.stamp > t + tol);
            if !closed {
                if self.rgb.len() > self.cfg.max_pending {
                    let r = self
                        .rgb
                        .pop_front()
                        .map(|w| w.raw.topic)
                        .unwrap_or_default();
                    emit(ReplayEvent::Skipped(Skipped {
                        topic: r,
                        stamp: Some(Time::from_nanos(t)),
                        reason: format!(
                            "no depth within ±{} ms while {} newer frames arrived",
                            tol as f64 / 1e6,
                            self.cfg.max_pending
                        ),
                    }))?;
                    continue;
                }
                return Ok(());
            }
            let Some(r) = self.rgb.pop_front() else {
                break;
            };
            let best = self
                .depth
                .iter()
                .enumerate()
                .filter(|(_, d)| (d.stamp - t).abs() <= tol)
                .min_by_key(|(_, d)| (d.stamp - t).abs())
                .map(|(i, _)| i);
            let Some(i) = best else {
                emit(ReplayEvent::Skipped(Skipped {
                    topic: r.raw.topic,
                    stamp: Some(Time::from_nanos(t)),
                    reason: format!("no depth image within ±{} ms", tol as f64 / 1e6),
                }))?;
                continue;
            };
            for _ in 0..i {
                self.depth.pop_front();
                self.unpaired += 1;
            }
            let Some(d) = self.depth.pop_front() else {
                break;
            };
            match self.frame(r, d) {
                Ok(f) => emit(ReplayEvent::Frame(Box::new(f)))?,
                Err(s) => emit(ReplayEvent::Skipped(s))?,
            }
        }
        Ok(())
    }

    fn frame(&mut self, r: Waiting, d: Waiting) -> std::result::Result<BagFrame, Skipped> {
        let stamp = Time::from_nanos(r.stamp);
        let fail = |topic: &str, reason: String| Skipped {
            topic: topic.to_string(),
            stamp: Some(stamp),
            reason,
        };
        let (rgb, width, height) = match MsgType::from_schema(&r.raw.schema) {
            Some(MsgType::CompressedImage) => CompressedImage::decode(&r.raw.data)
                .and_then(|c| c.to_rgb())
                .map_err(|e| fail(&r.raw.topic, e.to_string()))?,
            _ => {
                let img =
                    Image::decode(&r.raw.data).map_err(|e| fail(&r.raw.topic, e.to_string()))?;
                let rgb = img
                    .to_rgb()
                    .map_err(|e| fail(&r.raw.topic, e.to_string()))?;
                (rgb, img.width, img.height)
            }
        };
        let dimg = Image::decode(&d.raw.data).map_err(|e| fail(&d.raw.topic, e.to_string()))?;
        let depth = dimg
            .to_depth_m()
            .map_err(|e| fail(&d.raw.topic, e.to_string()))?;
        if (dimg.width, dimg.height) != (width, height) {
            return Err(fail(
                &d.raw.topic,
                format!(
                    "depth is {}×{} but RGB {width}×{height}: register the depth to the colour \
                     camera (aligned_depth_to_color)",
                    dimg.width, dimg.height
                ),
            ));
        }
        let odom = match &self.cfg.odom_topic {
            None => None,
            Some(topic) => {
                let near = self
                    .odom
                    .iter()
                    .min_by_key(|(s, _)| (s - r.stamp).abs())
                    .filter(|(s, _)| (s - r.stamp).abs() <= self.cfg.odom_tolerance_ns);
                match near {
                    Some((_, o)) => Some(o.clone()),
                    None => {
                        return Err(fail(
                            topic,
                            format!(
                                "no odometry within ±{} ms of the frame",
                                self.cfg.odom_tolerance_ns as f64 / 1e6
                            ),
                        ));
                    }
                }
            }
        };
        let index = self.next_index;
        self.next_index += 1;
        Ok(BagFrame {
            index,
            stamp,
            depth_stamp: Time::from_nanos(d.stamp),
            width,
            height,
            rgb,
            depth,
            odom,
        })
    }
}
