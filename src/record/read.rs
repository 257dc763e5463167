//! Reading a recording back: a whole-file pass (tolerant of a truncated file: every
//! complete chunk still reads), and per-episode access.

use super::{EpisodeMsg, RecordError, StateMsg, StepMsg};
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
}

#[derive(serde::Deserialize)]
struct RawImageMsg {
    data: String,
}

impl Recording {
    /// Reads every message of a recording.
    pub fn open(path: &Path) -> Result<Recording, RecordError> {
        let bytes = std::fs::read(path).map_err(|error| RecordError::Io { path: path.to_owned(), error })?;
        Recording::from_bytes(path, &bytes)
    }

    /// Reads every message of recording bytes; `path` names it in messages.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Recording, RecordError> {
        let fmt = |message: String| RecordError::Format { path: path.to_owned(), message };
        let mut headers: BTreeMap<u64, EpisodeMsg> = BTreeMap::new();
        let mut steps: BTreeMap<u64, Vec<StepMsg>> = BTreeMap::new();
        let mut states: BTreeMap<u64, Vec<StateMsg>> = BTreeMap::new();
        let mut frames: BTreeMap<u64, Vec<Vec<u8>>> = BTreeMap::new();
        let mut attachments = BTreeMap::new();
        let mut truncated = false;
        let mut current_obs_episode = 0u64;
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(fmt("not an MCAP file (no MCAP magic at the start)".into()));
        }
        let records = mcap::read::LinearReader::new(bytes).map_err(|e| fmt(format!("not an MCAP file: {e}")))?;
        for rec in records {
            match rec {
                Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                    attachments.insert(header.name.clone(), String::from_utf8_lossy(&data).into_owned());
                }
                Ok(_) => {}
                Err(_) => {
                    truncated = true;
                    break;
                }
            }
        }
        // Messages (in chunks) through the message stream, which decompresses them.
        for m in mcap::MessageStream::new(bytes).map_err(|e| fmt(format!("not an MCAP file: {e}")))? {
            let m = match m {
                Ok(m) => m,
                Err(_) => {
                    truncated = true;
                    break;
                }
            };
            let bad = |what: &str, e: serde_json::Error| fmt(format!("a {what} message does not decode: {e}"));
            match m.channel.topic.as_str() {
                "/bge/episode" => {
                    let h: EpisodeMsg = serde_json::from_slice(&m.data).map_err(|e| bad("bge.Episode", e))?;
                    current_obs_episode = h.episode;
                    headers.insert(h.episode, h);
                }
                "/bge/step" => {
                    let s: StepMsg = serde_json::from_slice(&m.data).map_err(|e| bad("bge.Step", e))?;
                    steps.entry(s.episode).or_default().push(s);
                }
                "/bge/state" => {
                    let s: StateMsg = serde_json::from_slice(&m.data).map_err(|e| bad("bge.State", e))?;
                    states.entry(s.episode).or_default().push(s);
                }
                "/bge/obs" => {
                    let img: RawImageMsg = serde_json::from_slice(&m.data).map_err(|e| bad("foxglove.RawImage", e))?;
                    let data = base64::engine::general_purpose::STANDARD
                        .decode(img.data.as_bytes())
                        .map_err(|e| fmt(format!("an observation's data is not base64: {e}")))?;
                    frames.entry(current_obs_episode).or_default().push(data);
                }
                _ => {}
            }
        }
        if headers.is_empty() {
            return Err(fmt(if truncated {
                "the file ends before its first complete chunk: no episode to read".into()
            } else {
                "no /bge/episode messages: not a BGE recording".into()
            }));
        }
        let mut episodes = Vec::new();
        for (i, header) in headers {
            let st = steps.remove(&i).unwrap_or_default();
            let sa = states.remove(&i).unwrap_or_default();
            let fr = frames.remove(&i).unwrap_or_default();
            // An episode cut off by truncation keeps the steps that have their state.
            let n = st.len().min(sa.len());
            episodes.push(EpisodeRecord { header, steps: st[..n].to_vec(), states: sa[..n].to_vec(), frames: fr });
        }
        Ok(Recording { path: path.to_owned(), episodes, attachments, truncated })
    }

    /// Episode `k`, or an error naming the range.
    pub fn episode(&self, k: usize) -> Result<&EpisodeRecord, RecordError> {
        self.episodes.get(k).ok_or_else(|| RecordError::Format {
            path: self.path.clone(),
            message: format!("no episode {k}: the recording has {} (0..{})", self.episodes.len(), self.episodes.len()),
        })
    }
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
        for m in s.stream_chunk(bytes, c).ok()? {
            let m = m.ok()?;
            if m.log_time == t {
                out.push((m.channel.topic.clone(), m.data.into_owned()));
            }
        }
    }
    Some(out)
}
