//! Reading a recording back: a whole-file pass (tolerant of a truncated file: every
//! complete chunk still reads), and per-episode access.

use super::{EpisodeMsg, RecordError, StateMsg, StepMsg};
use crate::observe::{Scene, SceneBox};
use crate::sim::BodyId;
use base64::Engine;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One episode read back.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// The header.
    pub header: EpisodeMsg,
    /// Steps, in order.
    pub steps: Vec<StepMsg>,
    /// States, in order.
    pub states: Vec<StateMsg>,
    /// Newest observation frame per step, interleaved.
    pub frames: Vec<Vec<u8>>,
}

/// A recording read back.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// Episodes, by index.
    pub episodes: Vec<EpisodeRecord>,
    /// Attachments by name (the levels' RON).
    pub attachments: BTreeMap<String, String>,
    /// The file ended early (no summary): what is here is every complete chunk.
    pub truncated: bool,
    /// How it ended early, for a message (`None` for a complete file).
    pub cut: Option<String>,
    /// How its messages are laid out wrong (a header numbered out of order or twice, steps
    /// under another episode's header or under none): empty for a file BGE wrote. What is
    /// there still reads; `bge verify` refuses it.
    pub problems: Vec<String>,
}

/// `/bge/obs` as the first format wrote it: `foxglove.RawImage` in JSON, data in base64.
#[derive(serde::Deserialize)]
struct JsonRawImage {
    data: String,
}

impl Recording {
    /// Reads every message of a recording.
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let bytes = crate::util::read_bounded(path, crate::limits::MAX_DATA_BYTES).map_err(|error| RecordError::Io { path: path.to_owned(), error })?;
        Recording::from_bytes(path, &bytes)
    }

    /// Reads every message of recording bytes; `path` names it in messages.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Recording, RecordError> {
        let fmt = |message: String| RecordError::format(path, message);
        let mut attachments = BTreeMap::new();
        let mut truncated = false;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(fmt("not an MCAP file (no MCAP magic at the start)".into()));
        }
        let file_len = bytes.len();
        let (end, unfinished) = scan_records(bytes).map_err(fmt)?;
        let bytes = &bytes[..end];
        // A file that stops mid-record was cut off (a killed recorder): what precedes the
        // cut is read. Any other error is corruption and fails the read, which is what
        // the chunk CRCs are for: a flipped byte must not pass for an early end.
        let records = mcap::read::LinearReader::new(bytes).map_err(|e| RecordError::format_from(path, "not an MCAP file", e))?;
        for (n, rec) in records.enumerate() {
            match rec {
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    attachments.insert(header.name.clone(), String::from_utf8_lossy(&data).into_owned());
                }
                Ok(_) => {}
                Err(e) if is_cut_off(&e) => {
                    truncated = true;
                    break;
                }
                Err(e) => return Err(RecordError::format_from(path, format_args!("corrupt: record {n} of the file"), e)),
            }
        }
        // Messages (in chunks) through the message stream, which decompresses them and
        // checks each chunk's CRC.
        let mut acc = Accumulator::new(file_len);
        truncated |= each_streamed_message(path, bytes, |topic, encoding, data| acc.add(path, topic, encoding, data))?;
        truncated |= unfinished.is_some();
        let cut = match unfinished {
            Some(u) => Some(u.describe(file_len)),
            None if truncated => Some(format!("the file ends early (at byte {file_len}, with no summary or footer): every complete chunk before it is read")),
            None => None,
        };
        acc.orphans();
        let Accumulator { headers, mut steps, mut states, mut frames, problems, .. } = acc;
        if headers.is_empty() {
            return Err(fmt(match &cut {
                Some(cut) => format!("no episode to read: {cut}, and no episode header precedes it"),
                None => "no /bge/episode messages: not a BGE recording".into(),
            }));
        }
        let mut episodes = Vec::new();
        for (i, header) in headers {
            let st = steps.remove(&i).unwrap_or_default();
            let sa = states.remove(&i).unwrap_or_default();
            let fr = frames.remove(&i).unwrap_or_default();
            episodes.push(EpisodeRecord::assemble(header, st, sa, fr, truncated));
        }
        Ok(Recording { path: path.to_owned(), episodes, attachments, truncated, cut, problems })
    }

    /// Episode `k`, or an error naming the range.
    pub fn episode(&self, k: usize) -> Result<&EpisodeRecord, RecordError> {
        self.episodes
            .get(k)
            .ok_or_else(|| RecordError::format(&self.path, format!("no episode {k}: the recording has {} (0..{})", self.episodes.len(), self.episodes.len())))
    }
}

/// The largest record (or decompressed chunk) a recording may hold, bytes: BGE writes
/// 1 MiB chunks (a chunk closes once past 1 MiB, so it holds at most that and one
/// message) and attaches levels of at most 16 MiB; a length field past this is damage, refused before anything is
/// allocated for it (a flipped length once asked for 7 EB).
const MAX_RECORD_BYTES: usize = 32 << 20;

/// Where a file that stops early stops, as [`scan_records`] found it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Unfinished {
    /// A chunk its recorder started and never finished (killed, or stopped by a full
    /// disk): its length is still the writer's placeholder. What follows is lost.
    Chunk { at: usize },
}

/// Walks the file's top-level records before the mcap crate parses them, and returns how
/// many leading bytes to read. It checks each attachment record's layout (mcap 0.26 slices
/// an attachment's body without checking that its header fits: a fuzzed name length made
/// it panic, "slice index starts at 824 but ends at 820"), and it finds a chunk that was
/// never finished: the mcap writer streams a chunk after a header whose length is
/// `u64::MAX`, and writes the real one only when the chunk is done, so a killed recorder's
/// file ends with such a chunk; the file is read up to it. A record that runs past the end
/// is left to the reader (a truncation).
fn scan_records(bytes: &[u8]) -> Result<(usize, Option<Unfinished>), String> {
    const ATTACHMENT: u8 = 0x09;
    const CHUNK: u8 = 0x06;
    const FOOTER: u8 = 0x02;
    let u32_at = |b: &[u8], at: usize| b.get(at..at + 4).map(|s| u32::from_le_bytes(s.try_into().unwrap_or([0; 4])) as usize);
    let u64_at = |b: &[u8], at: usize| b.get(at..at + 8).map(|s| u64::from_le_bytes(s.try_into().unwrap_or([0; 8])));
    let mut at = mcap::MAGIC.len();
    while let Some(&op) = bytes.get(at) {
        let Some(len) = u64_at(bytes, at + 1) else {
            // The file stops inside a record's opcode and length. A chunk's placeholder
            // length is all ones: as far as it goes, it is the start of an unfinished chunk.
            let rest = &bytes[at + 1..];
            if op == CHUNK && rest.iter().all(|&b| b == 0xff) {
                return Ok((at, Some(Unfinished::Chunk { at })));
            }
            return Ok((bytes.len(), None));
        };
        if op == CHUNK && len == u64::MAX {
            return Ok((at, Some(Unfinished::Chunk { at })));
        }
        let start = at + 9;
        // A chunk being finished: its length is written, but its header's sizes are still
        // the placeholder's (the writer rewrites the header in place once the data is out;
        // a kill between the two writes leaves this). No finished chunk has them.
        if op == CHUNK {
            let uncompressed = u64_at(bytes, start + 16);
            let name_len = u32_at(bytes, start + 28);
            let compressed = name_len.and_then(|n| u64_at(bytes, start + 32 + n));
            if uncompressed == Some(u64::MAX) || compressed == Some(u64::MAX) {
                return Ok((at, Some(Unfinished::Chunk { at })));
            }
        }
        let Some(end) = usize::try_from(len).ok().and_then(|l| start.checked_add(l)).filter(|&e| e <= bytes.len()) else { return Ok((bytes.len(), None)) };
        if op == ATTACHMENT {
            let body = &bytes[start..end];
            let fits = (|| {
                let mut p = 16; // log time, create time
                for _ in 0..2 {
                    let n = u32_at(body, p)?; // name, then media type
                    p = p.checked_add(4)?.checked_add(n)?;
                }
                let data = usize::try_from(u64_at(body, p)?).ok()?;
                p.checked_add(8)?.checked_add(data)?.checked_add(4).filter(|&e| e <= body.len())
            })();
            if fits.is_none() {
                return Err(format!("corrupt: the attachment record at byte {at} does not hold its own header and data"));
            }
        }
        if op == FOOTER {
            return Ok((bytes.len(), None));
        }
        at = end;
    }
    Ok((bytes.len(), None))
}

impl Unfinished {
    /// What the reader says about it.
    fn describe(self, file_len: usize) -> String {
        match self {
            Unfinished::Chunk { at } => format!(
                "the file ends inside a chunk its recorder never finished (at byte {at} of {file_len}; a recorder killed or stopped by a full disk): what precedes it is read, its messages are lost"
            ),
        }
    }
}

/// Every message of the file in order, through the sans-io reader with each chunk's CRC
/// checked before any of its messages is handed out, the whole data section's CRC checked
/// at its end (a flipped byte between chunks, in a message index, is damage too) and every
/// record's length bounded. Returns whether the file stops early; damage is an error.
fn each_streamed_message(path: &Path, bytes: &[u8], mut f: impl FnMut(&str, &str, &[u8]) -> Result<(), RecordError>) -> Result<bool, RecordError> {
    use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
    let options =
        LinearReaderOptions::default().with_prevalidate_chunk_crcs(true).with_validate_data_section_crc(true).with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = MessageReader::new_with_options(options);
    let (mut n, mut rest) = (0usize, bytes);
    while let Some(event) = reader.next_event() {
        match event {
            Ok(MessageReadEvent::ReadRequest(need)) => {
                let k = need.min(rest.len());
                reader.insert(k).copy_from_slice(&rest[..k]);
                reader.notify_read(k);
                rest = &rest[k..];
            }
            Ok(MessageReadEvent::Message(m)) => {
                f(&m.channel.topic, &m.channel.message_encoding, &m.data)?;
                n += 1;
            }
            Err(e) if is_cut_off(&e) => return Ok(true),
            Err(e) => return Err(RecordError::format_from(path, format_args!("corrupt: after message {n}"), e)),
        }
    }
    Ok(false)
}

/// Whether an MCAP read error means the file stops early (a cut, not damage).
fn is_cut_off(e: &mcap::McapError) -> bool {
    match e {
        mcap::McapError::UnexpectedEof => true,
        mcap::McapError::Io(io) => io.kind() == std::io::ErrorKind::UnexpectedEof,
        _ => false,
    }
}

/// The largest `bge.Step` message, bytes (BGE writes about 300).
const MAX_STEP_MESSAGE: usize = 64 << 10;
/// The largest `bge.Episode` or `bge.State` message, bytes (a few KB with the most bodies
/// a level can hold).
const MAX_JSON_MESSAGE: usize = 4 << 20;
/// The largest `/bge/obs` message, bytes: an 84 × 84 frame of at most 3 channels (the
/// schema's `size² × channels`) and the image's few fields.
const MAX_OBS_MESSAGE: usize = crate::observe::OBS_SIZE * crate::observe::OBS_SIZE * 3 + 4096;

/// Decoded messages, gathered by episode, and what is wrong with how they are laid out.
#[derive(Default)]
struct Accumulator {
    headers: BTreeMap<u64, EpisodeMsg>,
    steps: BTreeMap<u64, Vec<StepMsg>>,
    states: BTreeMap<u64, Vec<StateMsg>>,
    frames: BTreeMap<u64, Vec<Vec<u8>>>,
    /// Observations carry no episode number: they belong to the last header seen.
    current_obs_episode: u64,
    /// The header seen last, if any: every step and state message belongs to it.
    current: Option<u64>,
    /// Headers seen so far.
    header_count: u64,
    /// How many step, state and observation messages the current episode may have: its
    /// header's `max_timesteps` + 1 (the reset's step 0), 0 before any header.
    cap: usize,
    /// The first few layout problems (a header numbered out of order or twice, a step whose
    /// episode is not the header before it): the file still reads (`bge render` draws what
    /// is there), and `bge verify` refuses it.
    problems: Vec<String>,
    /// What the kept messages hold in memory, bytes, and how much they may
    /// ([`crate::limits::decoded_budget`] of the file's size).
    held: u64,
    budget: u64,
    file_len: u64,
}

impl Accumulator {
    /// An empty accumulator for a file of `file_len` bytes.
    fn new(file_len: usize) -> Accumulator {
        Accumulator { budget: crate::limits::decoded_budget(file_len as u64), file_len: file_len as u64, ..Default::default() }
    }

    /// Counts `bytes` more kept in memory; past the budget the file is refused.
    fn hold(&mut self, path: &Path, bytes: usize) -> Result<(), RecordError> {
        self.held = self.held.saturating_add(bytes as u64);
        if self.held > self.budget {
            return Err(RecordError::Format {
                path: path.to_owned(),
                cause: None,
                message: format!(
                    "its messages decode to more than {} MB, the most a file of {} KB may hold ({}× its size, at least {} MB): refused as a decompression bomb (BGE's own recordings decode to about 19× their size)",
                    self.budget >> 20,
                    self.file_len.div_ceil(1024),
                    crate::limits::MAX_DECODED_RATIO,
                    crate::limits::MIN_DECODED_BYTES >> 20
                ),
            });
        }
        Ok(())
    }

    fn problem(&mut self, p: String) {
        if self.problems.len() < 8 {
            self.problems.push(p);
        }
    }

    fn add(&mut self, path: &Path, topic: &str, encoding: &str, data: &[u8]) -> Result<(), RecordError> {
        let fmt = |message: String| RecordError::format(path, message);
        let bad = |what: &str, e: serde_json::Error| RecordError::format_from(path, format_args!("a {what} message does not decode"), e);
        // Each message's size is bounded by what its schema can hold, before it is decoded.
        let limit = match topic {
            "/bge/step" => MAX_STEP_MESSAGE,
            "/bge/episode" | "/bge/state" => MAX_JSON_MESSAGE,
            "/bge/obs" if encoding == "json" => MAX_OBS_MESSAGE * 4 / 3 + 4096,
            "/bge/obs" => MAX_OBS_MESSAGE,
            _ => usize::MAX,
        };
        if data.len() > limit {
            return Err(fmt(format!("corrupt: a {topic} message of {} bytes, more than such a message can hold ({limit})", data.len())));
        }
        match topic {
            "/bge/episode" => {
                let h: EpisodeMsg = serde_json::from_slice(data).map_err(|e| bad("bge.Episode", e))?;
                let n = self.header_count;
                self.header_count += 1;
                if self.headers.contains_key(&h.episode) {
                    self.problem(format!("episode header {n} is numbered {}, as an earlier header is: an episode is claimed twice", h.episode));
                } else if h.episode != n {
                    self.problem(format!("episode header {n} is numbered {}: headers are numbered 0, 1, 2… in file order", h.episode));
                }
                self.current_obs_episode = h.episode;
                self.current = Some(h.episode);
                self.cap = h.config.max_timesteps as usize + 1;
                if !self.headers.contains_key(&h.episode) {
                    self.hold(path, data.len() + std::mem::size_of::<EpisodeMsg>())?;
                    self.headers.insert(h.episode, h);
                }
            }
            "/bge/step" => {
                let s: StepMsg = serde_json::from_slice(data).map_err(|e| bad("bge.Step", e))?;
                if self.current != Some(s.episode) {
                    let after = self.current.map_or("before any episode header".to_owned(), |c| format!("after the header of episode {c}"));
                    self.problem(format!(
                        "a bge.Step of episode {} (step {}) comes {after}: every step belongs to the header before it",
                        s.episode, s.record.step
                    ));
                }
                let (cap, e) = (self.cap, s.episode);
                if self.steps.get(&e).map_or(0, Vec::len) >= cap {
                    // Not kept (what a file can make the reader hold stays bounded); verify
                    // refuses the file.
                    self.problem(format!("episode {e} has more bge.Step messages than its header's max_timesteps allows ({cap} with the reset's)"));
                    return Ok(());
                }
                self.hold(path, std::mem::size_of::<StepMsg>())?;
                self.steps.entry(e).or_default().push(s);
            }
            "/bge/state" => {
                let s: StateMsg = serde_json::from_slice(data).map_err(|e| bad("bge.State", e))?;
                if self.current != Some(s.episode) {
                    let after = self.current.map_or("before any episode header".to_owned(), |c| format!("after the header of episode {c}"));
                    self.problem(format!("a bge.State of episode {} (step {}) comes {after}: every state belongs to the header before it", s.episode, s.step));
                }
                let (cap, e) = (self.cap, s.episode);
                if self.states.get(&e).map_or(0, Vec::len) >= cap {
                    // Not kept (what a file can make the reader hold stays bounded); verify
                    // refuses the file.
                    self.problem(format!("episode {e} has more bge.State messages than its header's max_timesteps allows ({cap} with the reset's)"));
                    return Ok(());
                }
                // The bodies' poses and names: about the JSON's size, and never more than
                // twice it.
                self.hold(path, std::mem::size_of::<StateMsg>() + 2 * data.len())?;
                self.states.entry(e).or_default().push(s);
            }
            "/bge/obs" => {
                let bytes = match encoding {
                    "protobuf" => {
                        use prost::Message;
                        let img = foxglove::messages::RawImage::decode(data)
                            .map_err(|e| RecordError::format_from(path, "a foxglove.RawImage message does not decode", e))?;
                        img.data.to_vec()
                    }
                    "json" => {
                        let img: JsonRawImage = serde_json::from_slice(data).map_err(|e| bad("foxglove.RawImage", e))?;
                        base64::engine::general_purpose::STANDARD
                            .decode(img.data.as_bytes())
                            .map_err(|e| RecordError::format_from(path, "an observation's data is not base64", e))?
                    }
                    other => return Err(fmt(format!("/bge/obs has message encoding {other:?}; BGE writes protobuf (and JSON before 0.2)"))),
                };
                if self.current.is_none() {
                    self.problem("an observation frame comes before any episode header".into());
                }
                let (cap, e) = (self.cap, self.current_obs_episode);
                let want = self.headers.get(&e).map(|h| crate::observe::OBS_SIZE * crate::observe::OBS_SIZE * h.config.frame_channels());
                if want.is_some_and(|w| w != bytes.len()) {
                    let n = self.frames.get(&e).map_or(0, |f| f.len());
                    self.problem(format!(
                        "episode {e}: observation frame {n} has {} bytes; its config makes {} (84 × 84 × channels)",
                        bytes.len(),
                        want.unwrap_or(0)
                    ));
                }
                if self.frames.get(&e).map_or(0, Vec::len) >= cap {
                    // Not kept (what a file can make the reader hold stays bounded); verify
                    // refuses the file.
                    self.problem(format!("episode {e} has more observation frames than its header's max_timesteps allows ({cap} with the reset's)"));
                    return Ok(());
                }
                self.hold(path, bytes.len() + std::mem::size_of::<Vec<u8>>())?;
                self.frames.entry(e).or_default().push(bytes);
            }
            _ => {}
        }
        Ok(())
    }

    /// Step and state messages of an episode without a header (its header deleted: they
    /// would be skipped unseen).
    fn orphans(&mut self) {
        let orphan = self.steps.keys().chain(self.states.keys()).find(|k| !self.headers.contains_key(k)).copied();
        if let Some(k) = orphan {
            self.problem(format!("steps of episode {k} are recorded, but no header of episode {k}"));
        }
    }
}

impl EpisodeRecord {
    fn assemble(header: EpisodeMsg, steps: Vec<StepMsg>, states: Vec<StateMsg>, frames: Vec<Vec<u8>>, cut_off: bool) -> EpisodeRecord {
        // An episode cut off by truncation keeps the steps that have their state and their
        // observation frame; in a complete file a mismatch stays, for `bge verify` to report.
        let (mut steps, mut states, mut frames) = (steps, states, frames);
        if cut_off {
            let n = steps.len().min(states.len()).min(frames.len());
            steps.truncate(n);
            states.truncate(n);
            frames.truncate(n);
        }
        EpisodeRecord { header, steps, states, frames }
    }

    /// The scene of recorded step `k`, drawn from the recorded state (not re-simulated).
    pub fn scene(&self, k: usize) -> Option<Scene> {
        let st = self.states.get(k)?;
        let h = &self.header;
        let mut gripper = None;
        let mut goal = None;
        let mut clutter = Vec::new();
        for (b, info) in st.bodies.iter().zip(&h.bodies) {
            match b.name {
                BodyId::Gripper => gripper = Some(b.pose),
                BodyId::Goal => goal = Some(SceneBox { pose: b.pose, half: info.half }),
                BodyId::Clutter(_) => clutter.push(SceneBox { pose: b.pose, half: info.half }),
                BodyId::Target => {} // a sensor, not a body: its place is in the header
            }
        }
        Some(Scene { gripper: gripper?, goal: goal?, target: [h.target[0], h.target[1]], target_radius: h.target[2], clutter, palette: h.palette })
    }
}

/// A recording opened for random access: the episode list up front, each episode's
/// messages read on demand through the summary's chunk index (only the chunks that
/// overlap the episode's time range are decompressed). A file without a summary (a
/// recorder that was killed) is read whole instead, every complete chunk of it.
pub struct IndexedRecording {
    /// The file.
    pub path: PathBuf,
    /// Every episode's header, in order.
    pub episodes: Vec<EpisodeMsg>,
    /// The levels' RON text by attachment name.
    pub attachments: BTreeMap<String, String>,
    /// The file ended early (no summary).
    pub truncated: bool,
    /// How it ended early, for a message (`None` for a complete file).
    pub cut: Option<String>,
    /// How its messages are laid out wrong, as far as opening it shows (headers numbered
    /// out of order or twice; for a file read whole, steps under another episode's header
    /// too): empty for a file BGE wrote. It still reads; `bge verify` refuses it.
    pub problems: Vec<String>,
    source: Source,
}

enum Source {
    Indexed { bytes: Vec<u8>, summary: Box<mcap::Summary> },
    Whole(Recording),
}

impl IndexedRecording {
    /// Opens a recording: reads the summary and the episode headers.
    pub fn open(path: &Path) -> Result<IndexedRecording, RecordError> {
        let bytes = crate::util::read_bounded(path, crate::limits::MAX_DATA_BYTES).map_err(|error| RecordError::Io { path: path.to_owned(), error })?;
        let fmt = |message: String| RecordError::format(path, message);
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(fmt("not an MCAP file (no MCAP magic at the start)".into()));
        }
        let (_, unfinished) = scan_records(&bytes).map_err(fmt)?;
        let summary = match mcap::Summary::read(&bytes) {
            Ok(Some(s)) if !s.chunk_indexes.is_empty() && unfinished.is_none() => s,
            _ => {
                let rec = Recording::from_bytes(path, &bytes)?;
                return Ok(IndexedRecording {
                    path: path.to_owned(),
                    episodes: rec.episodes.iter().map(|e| e.header.clone()).collect(),
                    attachments: rec.attachments.clone(),
                    truncated: rec.truncated,
                    cut: rec.cut.clone(),
                    problems: rec.problems.clone(),
                    source: Source::Whole(rec),
                });
            }
        };
        // One checked pass over every chunk (CRCs, record lengths) before any is read
        // through the index, which trusts them; it also gathers the episode headers.
        let mut acc = Accumulator::new(bytes.len());
        each_streamed_message(path, &bytes, |topic, encoding, data| if topic == "/bge/episode" { acc.add(path, topic, encoding, data) } else { Ok(()) })?;
        if acc.headers.is_empty() {
            return Err(fmt("no /bge/episode messages: not a BGE recording".into()));
        }
        let mut attachments = BTreeMap::new();
        for a in &summary.attachment_indexes {
            if let Ok(att) = mcap::read::attachment(&bytes, a) {
                attachments.insert(att.name.clone(), String::from_utf8_lossy(&att.data).into_owned());
            }
        }
        Ok(IndexedRecording {
            path: path.to_owned(),
            episodes: acc.headers.into_values().collect(),
            attachments,
            truncated: false,
            cut: None,
            problems: acc.problems,
            source: Source::Indexed { bytes, summary: Box::new(summary) },
        })
    }

    /// Episode `k` in full: steps, states and observation frames.
    pub fn load(&self, k: usize) -> Result<EpisodeRecord, RecordError> {
        self.load_checked(k).map(|(ep, _)| ep)
    }

    /// Episode `k` and how its messages are laid out wrong (steps of another episode in its
    /// time range, more messages than its header allows), for a reader to warn of.
    pub fn load_checked(&self, k: usize) -> Result<(EpisodeRecord, Vec<String>), RecordError> {
        let fmt = |message: String| RecordError::format(&self.path, message);
        let header =
            self.episodes.get(k).ok_or_else(|| fmt(format!("no episode {k}: the recording has {} (0..{})", self.episodes.len(), self.episodes.len())))?;
        match &self.source {
            Source::Whole(rec) => rec.episode(k).map(|ep| (ep.clone(), Vec::new())),
            Source::Indexed { bytes, summary } => {
                let t0 = header.start_time_ns;
                let t1 = self.episodes.get(k + 1).map_or(u64::MAX, |h| h.start_time_ns);
                let mut acc = Accumulator {
                    current_obs_episode: header.episode,
                    current: Some(header.episode),
                    cap: header.config.max_timesteps as usize + 1,
                    ..Accumulator::new(bytes.len())
                };
                let overlaps = |c: &mcap::records::ChunkIndex| c.message_start_time < t1 && c.message_end_time >= t0;
                each_message(&self.path, bytes, summary, overlaps, |m| {
                    if (t0..t1).contains(&m.log_time) && m.channel.topic != "/bge/episode" {
                        acc.add(&self.path, &m.channel.topic, &m.channel.message_encoding, &m.data)?;
                    }
                    Ok(())
                })?;
                let i = header.episode;
                let ep = EpisodeRecord::assemble(
                    header.clone(),
                    acc.steps.remove(&i).unwrap_or_default(),
                    acc.states.remove(&i).unwrap_or_default(),
                    acc.frames.remove(&i).unwrap_or_default(),
                    false,
                );
                Ok((ep, acc.problems))
            }
        }
    }
}

/// Decompresses the chunks that `which` selects, in file order, and hands each of their
/// messages to `f`; a chunk that does not read is an error naming its offset.
fn each_message<'a>(
    path: &Path,
    bytes: &'a [u8],
    summary: &'a mcap::Summary,
    which: impl Fn(&mcap::records::ChunkIndex) -> bool,
    mut f: impl FnMut(&mcap::Message<'a>) -> Result<(), RecordError>,
) -> Result<(), RecordError> {
    let bad =
        |c: &mcap::records::ChunkIndex, e: mcap::McapError| RecordError::format_from(path, format_args!("MCAP chunk at byte {}", c.chunk_start_offset), e);
    for c in summary.chunk_indexes.iter().filter(|c| which(c)) {
        // The index's offsets are the file's word: in bounds before they slice anything.
        let fits = c.chunk_start_offset.checked_add(c.chunk_length).is_some_and(|end| end <= bytes.len() as u64) && c.chunk_length >= 9;
        if !fits {
            return Err(bad(c, mcap::McapError::BadIndex));
        }
        for m in summary.stream_chunk(bytes, c).map_err(|e| bad(c, e))? {
            f(&m.map_err(|e| bad(c, e))?)?;
        }
    }
    Ok(())
}

/// The time range of each chunk, from the summary (for seeking without a full pass):
/// `(start_ns, end_ns)` per chunk; `None` when the file has no summary (truncated).
pub fn chunk_times(bytes: &[u8]) -> Option<Vec<(u64, u64)>> {
    let s = mcap::Summary::read(bytes).ok().flatten()?;
    Some(s.chunk_indexes.iter().map(|c| (c.message_start_time, c.message_end_time)).collect())
}

/// Every message at log time `t` (ns), read through the summary's chunk index: only the
/// chunks whose time range holds `t` are decompressed. Returns `(topic, json bytes)`.
pub fn messages_at(bytes: &[u8], t: u64) -> Option<Vec<(String, Vec<u8>)>> {
    let s = mcap::Summary::read(bytes).ok().flatten()?;
    let mut out = Vec::new();
    for c in s.chunk_indexes.iter().filter(|c| c.message_start_time <= t && t <= c.message_end_time) {
        if c.chunk_start_offset.checked_add(c.chunk_length).is_none_or(|end| end > bytes.len() as u64) || c.chunk_length < 9 {
            return None;
        }
        for m in s.stream_chunk(bytes, c).ok()? {
            let m = m.ok()?;
            if m.log_time == t {
                out.push((m.channel.topic.clone(), m.data.into_owned()));
            }
        }
    }
    Some(out)
}
