//! Reading a bag's bytes: a rosbag2 folder's `metadata.yaml`, and the MCAP records in file
//! order with their channels (damage reported where it is met, as a skip reason).

use super::*;

/// What a rosbag2 folder's `metadata.yaml` says about its storage (read with a line scan: the
/// few keys needed, no YAML dependency).
#[derive(Debug, Default, PartialEq)]
pub(super) struct Rosbag2Metadata {
    pub(super) storage: Option<String>,
    pub(super) files: Vec<String>,
    pub(super) compression_mode: Option<String>,
    pub(super) compression_format: Option<String>,
}

impl Rosbag2Metadata {
    /// `dir/metadata.yaml`, or `None` when the folder has none.
    pub(super) fn read(dir: &Path) -> Result<Option<Self>> {
        let p = dir.join("metadata.yaml");
        if !p.exists() {
            return Ok(None);
        }
        let text = String::from_utf8_lossy(&crate::error::read_regular(&p)?).into_owned();
        Ok(Some(Self::parse(&text)))
    }

    pub(super) fn parse(text: &str) -> Self {
        let mut m = Self::default();
        let mut in_files = false;
        for line in text.lines() {
            let t = line.trim();
            if in_files {
                if let Some(f) = t.strip_prefix("- ") {
                    m.files.push(unquote(f).to_string());
                    continue;
                }
                in_files = false;
            }
            let value = |key: &str| t.strip_prefix(key).map(|v| unquote(v.trim()).to_string());
            if let Some(v) = value("storage_identifier:") {
                m.storage = Some(v);
            } else if let Some(v) = value("compression_mode:") {
                m.compression_mode = Some(v);
            } else if let Some(v) = value("compression_format:") {
                m.compression_format = Some(v);
            } else if t == "relative_file_paths:" {
                in_files = true;
            }
        }
        m
    }

    /// Opens the bag file it names, or says why tinynav cannot.
    pub(super) fn open(&self, dir: &Path) -> Result<Bag> {
        let what = dir.display().to_string();
        if let Some(st) = self.storage.as_deref().filter(|s| *s != "mcap") {
            return Err(bag_err(
                what,
                format!(
                    "rosbag2 storage {st:?} (metadata.yaml): tinynav reads the MCAP storage; \
                     convert with `ros2 bag convert`"
                ),
            ));
        }
        if self
            .compression_mode
            .as_deref()
            .is_some_and(|m| m.eq_ignore_ascii_case("file"))
        {
            return Err(bag_err(
                what,
                format!(
                    "file-compressed bag (metadata.yaml: compression_mode FILE, format {}): \
                     decompress {} first (e.g. `zstd -d`), or record with MCAP chunk compression",
                    self.compression_format.as_deref().unwrap_or("unknown"),
                    self.files.join(", ")
                ),
            ));
        }
        match self.files.as_slice() {
            [one] => Bag::open(dir.join(one)),
            [] => Err(bag_err(what, "metadata.yaml lists no bag file")),
            many => Err(bag_err(
                what,
                format!("{} bag files (a split bag): pass one of them", many.len()),
            )),
        }
    }
}

pub(super) fn unquote(s: &str) -> &str {
    s.trim_matches(|c| c == '"' || c == '\'')
}

/// Channels seen (from the summary, or from the records as they come): id → (topic, schema
/// name, message encoding).
#[derive(Default)]
pub(super) struct Channels {
    pub(super) by_id: std::collections::HashMap<u16, (String, String, String)>,
    pub(super) schemas: std::collections::HashMap<u16, String>,
}

/// Largest record (or decompressed chunk) read: far above any camera frame, far below what a
/// corrupt length field could make an allocation ask for.
pub(super) const RECORD_LIMIT: usize = 1 << 30;

pub(super) enum ReadError {
    /// The bag is damaged here.
    Bag(String),
    /// The callback failed (passed on as is).
    Callback(Error),
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReadError::Bag(s) => f.write_str(s),
            ReadError::Callback(e) => write!(f, "{e}"),
        }
    }
}

/// Reads the records of `buf` — a whole file (`whole`: start magic expected, the end may be
/// missing) or one chunk record — with the MCAP crate's sans-I/O reader: chunk CRCs checked
/// before their messages are yielded, record lengths capped at [`RECORD_LIMIT`]. Messages go to
/// `f`; schema and channel records update `channels`.
pub(super) fn read_records(
    buf: &[u8],
    whole: bool,
    channels: &mut Channels,
    f: &mut dyn FnMut(Raw) -> Result<bool>,
) -> std::result::Result<(), ReadError> {
    use mcap::records::Record;
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let opts = LinearReaderOptions::default()
        .with_skip_start_magic(!whole)
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        // A whole file's data section CRC (checked at its end) catches damage no chunk CRC
        // covers: a record's opcode flipped to an unknown one is otherwise skipped silently.
        .with_validate_data_section_crc(whole)
        .with_record_length_limit(RECORD_LIMIT);
    let mut reader = LinearReader::new_with_options(opts);
    let mut rest = buf;
    // The decoder is a dependency: a panic on hostile bytes there becomes a damaged bag.
    let step = |reader: &mut LinearReader, rest: &mut &[u8]| {
        catch_unwind(AssertUnwindSafe(
            || -> std::result::Result<Option<(u8, Vec<u8>)>, String> {
                loop {
                    match reader.next_event() {
                        None => return Ok(None),
                        Some(Err(e)) => return Err(e.to_string()),
                        Some(Ok(LinearReadEvent::ReadRequest(n))) => {
                            let n = n.min(rest.len());
                            if n == 0 {
                                // End of the buffer: the end of a chunk slice, or — in a whole file
                                // before its data end record — a file cut short.
                                return if whole {
                                    Err("the file ends inside its data section (cut short?)".into())
                                } else {
                                    Ok(None)
                                };
                            }
                            reader.insert(n).copy_from_slice(&rest[..n]);
                            reader.notify_read(n);
                            *rest = &rest[n..];
                        }
                        Some(Ok(LinearReadEvent::Record { data, opcode })) => {
                            return Ok(Some((opcode, data.to_vec())));
                        }
                    }
                }
            },
        ))
        .unwrap_or_else(|_| Err("the MCAP decoder failed on it".into()))
    };
    loop {
        let (opcode, data) = match step(&mut reader, &mut rest) {
            Ok(Some(r)) => r,
            Ok(None) => return Ok(()),
            Err(e) => return Err(ReadError::Bag(e)),
        };
        let record = catch_unwind(AssertUnwindSafe(|| mcap::read::parse_record(opcode, &data)))
            .map_err(|_| ReadError::Bag("the MCAP decoder failed on a record".into()))?
            .map_err(|e| ReadError::Bag(e.to_string()))?;
        match record {
            Record::Schema { header, .. } => {
                channels.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                let schema = channels
                    .schemas
                    .get(&c.schema_id)
                    .cloned()
                    .unwrap_or_default();
                channels.by_id.entry(c.id).or_insert((
                    c.topic.clone(),
                    schema,
                    c.message_encoding.clone(),
                ));
            }
            Record::Message { header, data } => {
                let Some((topic, schema, encoding)) = channels.by_id.get(&header.channel_id) else {
                    return Err(ReadError::Bag(format!(
                        "a message on channel {} that was never declared",
                        header.channel_id
                    )));
                };
                let raw = Raw {
                    topic: topic.clone(),
                    schema: schema.clone(),
                    encoding: encoding.clone(),
                    log_time: header.log_time,
                    publish_time: header.publish_time,
                    sequence: header.sequence,
                    data: data.into_owned(),
                };
                if !f(raw).map_err(ReadError::Callback)? {
                    return Ok(());
                }
            }
            Record::DataEnd(_) | Record::Footer(_) if whole => return Ok(()),
            _ => {}
        }
    }
}
