//! Episodes recorded to MCAP (the mcap crate): chunked and zstd-compressed, one channel per
//! topic registered once, log time = simulated time, episodes one after another.
//!
//! | topic | schema | per |
//! |---|---|---|
//! | `/bge/episode` | `bge.Episode` (JSON) | episode: level, seed, config, policy and its sha256, bodies, outcome |
//! | `/bge/step` | `bge.Step` (JSON) | agent step: action, reward, return, flags, distances |
//! | `/bge/state` | `bge.State` (JSON) | agent step: every body's pose and velocity |
//! | `/bge/obs` | `foxglove.RawImage` (protobuf) | agent step: the newest observation frame (mono8 / rgb8), frame `agent` |
//! | `/bge/scene` | `foxglove.SceneUpdate` (protobuf) | episode: the table from above for Foxglove / Lichtblick's 3-D panel, each body an entity locked to its own frame |
//! | `/tf` | `foxglove.FrameTransforms` (protobuf) | agent step: `world → gripper` (its pose), `gripper → agent`, `world → goal`, `world → clutter N`: what moves the scene's bodies |
//!
//! The level's RON text is an attachment. Step 0 of an episode is the state after the
//! reset's no-ops (it has no action). Optional fields are left out when they have no value.
//! Recordings of the first format (before 0.2: `/bge/obs` and `/bge/scene` as JSON, no
//! `/tf`) still read; see [`read`]. `assets/foxglove-layout.json` opens a recording in
//! Foxglove or Lichtblick with the scene, the observation and the reward plot arranged.
//! Seeds are written as decimal strings, so that a JavaScript reader keeps them exact: the
//! rule, and where it applies, is [`u64_text`]'s.

pub mod episode;
pub mod read;
pub mod schemas;
pub mod u64_text;

pub use episode::{EpisodeRecorder, header_at_reset};

use crate::config::EnvConfig;
use crate::sim::{CurriculumState, LeftWorld, Outcome, Palette, StepRecord};
use crate::state::BodyState;
use foxglove::messages::{FrameTransforms, RawImage, SceneUpdate};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// A recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened, read or written (a full file system is "no space
    /// left on PATH").
    #[error("{}", crate::util::io_message(.path, .error))]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        error: std::io::Error,
    },
    /// The MCAP layer refused.
    #[error("{path}: MCAP: {error}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the mcap crate said.
        #[source]
        error: mcap::McapError,
    },
    /// The file is MCAP but not a BGE recording, or a message does not decode.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong (with the cause's words, when there is one).
        message: String,
        /// The decoder's error behind it, if one is.
        #[source]
        cause: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
}

impl RecordError {
    /// A [`RecordError::Format`] of `path` with no other error behind it.
    pub fn format(path: &Path, message: impl Into<String>) -> RecordError {
        RecordError::Format { path: path.to_owned(), message: message.into(), cause: None }
    }

    /// A [`RecordError::Format`] of `path` caused by `cause`: the message is `what: cause`.
    pub fn format_from(path: &Path, what: impl std::fmt::Display, cause: impl std::error::Error + Send + Sync + 'static) -> RecordError {
        RecordError::Format { path: path.to_owned(), message: format!("{what}: {cause}"), cause: Some(Box::new(cause)) }
    }
}

/// A body of the scene, as the episode header lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyInfo {
    /// Which body (serialised as its name: `gripper`, `goal` or `clutter N`).
    pub name: crate::sim::BodyId,
    /// Half extents of a rectangle (goal, clutter); the gripper's are its U's bounds.
    pub half: [f32; 2],
}

/// `bge.Episode`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMsg {
    /// Index in the recording.
    pub episode: u64,
    /// The seed the episode was reset with (None: reset without one, not reproducible);
    /// in JSON its decimal string ([`u64_text`]).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "u64_text::option")]
    pub seed: Option<u64>,
    /// The level's name.
    pub level: String,
    /// The attachment holding the level's RON text.
    pub level_attachment: String,
    /// The config in force (the level's after overrides); its `seed` in JSON is a decimal
    /// string ([`u64_text`]).
    #[serde(with = "u64_text::config")]
    pub config: EnvConfig,
    /// The curriculum's state at the reset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<CurriculumState>,
    /// `random`, a model path, or `keyboard`.
    pub policy: String,
    /// sha256 of the model file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_sha256: Option<String>,
    /// Log time of step 0, ns.
    pub start_time_ns: u64,
    /// Agent steps.
    pub steps: u32,
    /// How it ended (None when the recording stopped mid-episode).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<Outcome>,
    /// Which body left, for a failure.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "crate::sim::left_world_text")]
    pub left_world: Option<LeftWorld>,
    /// The episode's return.
    pub episode_return: f32,
    /// Colours in force.
    pub palette: Palette,
    /// The dynamic and kinematic bodies, in state order.
    pub bodies: Vec<BodyInfo>,
    /// Target centre and radius.
    pub target: [f32; 3],
    /// Which observation raster drew the episode's frames ([`episode::raster_fingerprint`]):
    /// `bge verify` compares the frames with its own only when its raster is this one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub raster: Option<String>,
}

/// `bge.Step`: a step's record and its episode's index in the recording (the JSON is
/// flat: `episode` next to the record's fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepMsg {
    /// Episode index.
    pub episode: u64,
    /// The step.
    #[serde(flatten)]
    pub record: StepRecord,
}

/// `bge.State`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateMsg {
    /// Episode index.
    pub episode: u64,
    /// Step number.
    pub step: u32,
    /// Every body, in the header's order.
    pub bodies: Vec<BodyState>,
}

/// One recorded step, kept in memory until its episode is written.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedStep {
    /// The step.
    pub step: StepMsg,
    /// The bodies.
    pub state: StateMsg,
    /// The newest observation frame, interleaved (84 × 84 × channels).
    pub frame: Vec<u8>,
}

/// One episode, buffered.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedEpisode {
    /// The header (its time and index are set when written).
    pub header: EpisodeMsg,
    /// Steps 0..=n.
    pub steps: Vec<RecordedStep>,
    /// The level's RON text.
    pub level_ron: String,
}

const NS_PER_FRAME: u64 = 20_000_000;

/// One step serialised: its place in the episode's time (physics frames since its reset),
/// where its `bge.Step` and `bge.State` JSON lie in the episode's buffer and its bodies'
/// poses in the episode's pose list, and its observation frame. The viewer messages carry
/// the log time, which only the writer knows (episodes are laid one after another), so the
/// writer encodes them, from templates ([`schemas::ViewerMessages`]).
#[derive(Debug, Clone)]
struct EncodedStep {
    frames: u64,
    step: std::ops::Range<usize>,
    state: std::ops::Range<usize>,
    poses: std::ops::Range<usize>,
    frame: Vec<u8>,
}

/// An episode serialised (in the worker that ran it, in parallel with the others), but for
/// its place in time, which only the writer knows.
#[derive(Debug, Clone)]
pub struct EncodedEpisode {
    header: EpisodeMsg,
    /// Every step's `bge.Step` and `bge.State` JSON, one after another.
    json: Vec<u8>,
    /// Every step's body poses, in the header's order.
    poses: Vec<[f32; 3]>,
    steps: Vec<EncodedStep>,
    level_ron: String,
}

impl RecordedEpisode {
    /// Serialises the episode as episode `index` of its recording.
    pub fn encode(mut self, index: u64) -> EncodedEpisode {
        self.header.episode = index;
        let n = self.steps.len();
        let mut json = Vec::with_capacity(n * 1024);
        let mut poses = Vec::with_capacity(n * self.header.bodies.len());
        let mut steps = Vec::with_capacity(n);
        for mut s in self.steps {
            s.step.episode = index;
            s.state.episode = index;
            let a = json.len();
            // Serialising these plain structs into a Vec cannot fail.
            let _ = serde_json::to_writer(&mut json, &s.step);
            let b = json.len();
            let _ = serde_json::to_writer(&mut json, &s.state);
            let p = poses.len();
            poses.extend(s.state.bodies.iter().map(|b| b.pose));
            steps.push(EncodedStep { frames: s.step.record.frames, step: a..b, state: b..json.len(), poses: p..poses.len(), frame: s.frame });
        }
        EncodedEpisode { header: self.header, json, poses, steps, level_ron: self.level_ron }
    }
}

/// A topic of a recording, and of a live view ([`crate::live`]): both register the same
/// channels, in this order, with the same schemas ([`Topic::schema`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// `/bge/episode`.
    Episode,
    /// `/bge/step`.
    Step,
    /// `/bge/state`.
    State,
    /// `/bge/obs`.
    Obs,
    /// `/bge/scene`.
    Scene,
    /// `/tf`.
    Tf,
}

impl Topic {
    /// Every topic, in the order of registration (and of [`Topic::index`]).
    pub const ALL: [Topic; 6] = [Topic::Episode, Topic::Step, Topic::State, Topic::Obs, Topic::Scene, Topic::Tf];

    /// Its place in [`Topic::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The topic's name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Episode => "/bge/episode",
            Topic::Step => "/bge/step",
            Topic::State => "/bge/state",
            Topic::Obs => "/bge/obs",
            Topic::Scene => "/bge/scene",
            Topic::Tf => "/tf",
        }
    }

    /// How its messages are encoded: `json` or `protobuf`.
    pub fn message_encoding(self) -> &'static str {
        match self {
            Topic::Episode | Topic::Step | Topic::State => "json",
            Topic::Obs | Topic::Scene | Topic::Tf => "protobuf",
        }
    }

    /// Its schema: name, encoding (`jsonschema` or `protobuf`) and data (a JSON schema's
    /// text, or a protobuf `FileDescriptorSet`).
    pub fn schema(self) -> foxglove::Schema {
        let json = |name: &str, text: String| foxglove::Schema::new(name, "jsonschema", text.into_bytes());
        match self {
            Topic::Episode => json("bge.Episode", schemas::episode_schema()),
            Topic::Step => json("bge.Step", schemas::step_schema()),
            Topic::State => json("bge.State", schemas::state_schema()),
            Topic::Obs => schemas::foxglove_schema::<RawImage>(),
            Topic::Scene => schemas::foxglove_schema::<SceneUpdate>(),
            Topic::Tf => schemas::foxglove_schema::<FrameTransforms>(),
        }
    }
}

/// Where the messages of episodes go: an MCAP file ([`Recorder`]) or a live view
/// ([`crate::live::LiveServer`]). [`EpisodeMessages`] makes them, the same for both.
pub trait MessageSink {
    /// One message on `topic` at log time `log_time_ns`.
    fn message(&mut self, topic: Topic, log_time_ns: u64, data: &[u8]) -> Result<(), RecordError>;
}

/// The one producer of an episode's messages, for every sink: [`EpisodeMessages::start`]
/// sends the episode's `/bge/episode` and `/bge/scene` at its start time, then
/// [`EpisodeMessages::step`] each step's `/bge/step`, `/bge/state`, `/tf` and `/bge/obs`.
pub struct EpisodeMessages {
    viewer: schemas::ViewerMessages,
    buf: Vec<u8>,
}

impl EpisodeMessages {
    /// Sends the episode's header (as it is: its index and `start_time_ns` are the log
    /// time's) and its scene, and returns the producer of its steps.
    pub fn start(header: &EpisodeMsg, sink: &mut dyn MessageSink) -> Result<EpisodeMessages, RecordError> {
        let t0 = header.start_time_ns;
        // Serialising this plain struct cannot fail.
        sink.message(Topic::Episode, t0, &serde_json::to_vec(header).unwrap_or_default())?;
        let mut buf = Vec::new();
        schemas::encode_into(&schemas::scene_update(header, t0), &mut buf);
        sink.message(Topic::Scene, t0, &buf)?;
        Ok(EpisodeMessages { viewer: schemas::ViewerMessages::new(header, header.config.frame_channels()), buf })
    }

    /// Sends one step at `t_ns`: its `bge.Step` and `bge.State` JSON, the bodies' poses (in
    /// the header's order) and the observation frame.
    pub fn step(
        &mut self,
        sink: &mut dyn MessageSink,
        t_ns: u64,
        step_json: &[u8],
        state_json: &[u8],
        poses: &[[f32; 3]],
        frame: Vec<u8>,
    ) -> Result<(), RecordError> {
        sink.message(Topic::Step, t_ns, step_json)?;
        sink.message(Topic::State, t_ns, state_json)?;
        schemas::encode_into(self.viewer.tf(t_ns, poses), &mut self.buf);
        sink.message(Topic::Tf, t_ns, &self.buf)?;
        schemas::encode_into(self.viewer.obs(t_ns, frame), &mut self.buf);
        sink.message(Topic::Obs, t_ns, &self.buf)
    }
}

/// The log time of a step `frames` physics frames after its episode's start at `t0_ns`.
pub fn step_time(t0_ns: u64, frames: u64) -> u64 {
    t0_ns + frames * NS_PER_FRAME
}

/// The start time of the episode after one whose last step was at `last_ns` (after the
/// next reset's `noops`).
pub fn next_episode_time(last_ns: u64, noops: u32) -> u64 {
    last_ns + (noops as u64 + 1) * NS_PER_FRAME
}

/// The MCAP file as a [`MessageSink`]: one channel per topic, sequence numbers counted.
struct McapSink<'a> {
    path: &'a Path,
    w: &'a mut McapWriter,
    channels: &'a [u16; 6],
    sequence: &'a mut u32,
}

impl MessageSink for McapSink<'_> {
    fn message(&mut self, topic: Topic, t: u64, data: &[u8]) -> Result<(), RecordError> {
        *self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader { channel_id: self.channels[topic.index()], sequence: *self.sequence, log_time: t, publish_time: t };
        self.w.write_to_known_channel(&header, data).map_err(|e| mcap_error(self.path, e))
    }
}

/// Where a recording's bytes go: a file, or (in tests) any seekable writer.
pub trait RecordSink: std::io::Write + std::io::Seek + Send {}
impl<T: std::io::Write + std::io::Seek + Send> RecordSink for T {}

type McapWriter = mcap::Writer<BufWriter<Box<dyn RecordSink>>>;

/// An MCAP error on `path`: an I/O error stays one (so a full disk reads "no space left on
/// PATH"), anything else is the mcap crate's message.
fn mcap_error(path: &Path, e: mcap::McapError) -> RecordError {
    match e {
        mcap::McapError::Io(error) => RecordError::Io { path: path.to_owned(), error },
        error => RecordError::Mcap { path: path.to_owned(), error },
    }
}

/// An MCAP file being written. Call [`Recorder::finish`]: the mcap writer's `Drop`
/// swallows errors. Each episode is written as chunks of its own and flushed to the file
/// when it is submitted, so a recorder killed at any moment (or stopped by a full disk)
/// leaves a file whose every submitted episode but the one being written reads.
pub struct Recorder {
    path: PathBuf,
    writer: Option<(McapWriter, [u16; 6])>,
    /// The file is created when the first episode is written ([`Recorder::create_deferred`]).
    deferred: bool,
    time_ns: u64,
    episodes: u64,
    sequence: u32,
    attached: BTreeMap<String, ()>,
    pending: BTreeMap<u64, EncodedEpisode>,
    next: u64,
}

impl Recorder {
    /// Creates the file and registers the schemas and channels.
    pub fn create(path: &Path) -> Result<Recorder, RecordError> {
        let mut r = Recorder::create_deferred(path)?;
        r.open()?;
        Ok(r)
    }

    /// A recorder that creates (or replaces) the file only when its first episode is
    /// written: a run that fails before it (a refused model, no backend) leaves a file
    /// already at `path` as it was. What can be checked now is: a target that exists and
    /// is not a regular file (a directory, a FIFO) is refused, and so is a missing folder.
    pub fn create_deferred(path: &Path) -> Result<Recorder, RecordError> {
        let io = |error: std::io::Error| RecordError::Io { path: path.to_owned(), error };
        if let Ok(m) = std::fs::metadata(path)
            && !m.is_file()
        {
            return Err(io(std::io::Error::new(std::io::ErrorKind::InvalidInput, "exists and is not a regular file (refusing to record into it)")));
        }
        let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            return Err(io(std::io::Error::new(std::io::ErrorKind::NotFound, format!("the folder {} does not exist", dir.display()))));
        }
        Ok(Recorder::new(path, None, true))
    }

    /// A recorder writing to `sink` (`path` names it in messages): for tests of what a
    /// failing file system does to a recording.
    pub fn on_sink(path: &Path, sink: Box<dyn RecordSink>) -> Result<Recorder, RecordError> {
        let w = Recorder::start(path, sink)?;
        Ok(Recorder::new(path, Some(w), false))
    }

    fn new(path: &Path, writer: Option<(McapWriter, [u16; 6])>, deferred: bool) -> Recorder {
        Recorder { path: path.to_owned(), writer, deferred, time_ns: 0, episodes: 0, sequence: 0, attached: BTreeMap::new(), pending: BTreeMap::new(), next: 0 }
    }

    /// Creates the file, if it is not yet.
    fn open(&mut self) -> Result<(), RecordError> {
        if self.deferred {
            let file = std::fs::File::create(&self.path).map_err(|error| RecordError::Io { path: self.path.clone(), error })?;
            self.writer = Some(Recorder::start(&self.path, Box::new(file))?);
            self.deferred = false;
        }
        Ok(())
    }

    /// Writes the header, schemas and channels.
    fn start(path: &Path, sink: Box<dyn RecordSink>) -> Result<(McapWriter, [u16; 6]), RecordError> {
        let mcap_err = |e| mcap_error(path, e);
        let mut w = mcap::WriteOptions::new()
            // zstd at its default level: on a random-action exp3 evaluation (2000 episodes,
            // `--jobs 2`, best of 5) it costs the same CPU time as LZ4 (+44% against +47%
            // without recording; level 1 no less) for files 2.5x smaller (54 MB against 135).
            // What remains is the frames themselves: without `/bge/obs` the cost is +27%.
            // Recordings written with LZ4 still read: the reader has both codecs.
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(0)
            .compression_threads(0)
            .chunk_size(Some(1 << 20))
            .profile("")
            .library(concat!("bge ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(sink))
            .map_err(mcap_err)?;
        let no_meta = BTreeMap::new();
        let mut ch = [0u16; 6];
        for topic in Topic::ALL {
            let schema = topic.schema();
            let sid = w.add_schema(&schema.name, &schema.encoding, &schema.data).map_err(mcap_err)?;
            ch[topic.index()] = w.add_channel(sid, topic.name(), topic.message_encoding(), &no_meta).map_err(mcap_err)?;
        }
        Ok((w, ch))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Whether the file has been created (a deferred recorder creates it with its first
    /// episode).
    pub fn created(&self) -> bool {
        !self.deferred
    }

    /// Queues episode `index` and writes every episode that is now next in order, so
    /// parallel workers still give a file with episodes one after another.
    pub fn submit(&mut self, index: u64, episode: RecordedEpisode) -> Result<(), RecordError> {
        self.submit_encoded(index, episode.encode(index))
    }

    /// [`Recorder::submit`] for an episode already encoded (by [`RecordedEpisode::encode`]
    /// with the same index) outside the recorder's lock.
    pub fn submit_encoded(&mut self, index: u64, episode: EncodedEpisode) -> Result<(), RecordError> {
        self.pending.insert(index, episode);
        while let Some(ep) = self.pending.remove(&self.next) {
            self.write_encoded(ep)?;
            self.next += 1;
        }
        Ok(())
    }

    fn write_encoded(&mut self, mut ep: EncodedEpisode) -> Result<(), RecordError> {
        self.open()?;
        let path = self.path.clone();
        let mcap_err = |e| mcap_error(&path, e);
        let (w, ch) = self.writer.as_mut().ok_or_else(|| RecordError::format(&path, "the recording is finished"))?;
        let index = self.episodes;
        let t0 = self.time_ns;
        if !self.attached.contains_key(&ep.header.level_attachment) {
            w.attach(&mcap::Attachment {
                log_time: t0,
                create_time: t0,
                name: ep.header.level_attachment.clone(),
                media_type: "text/x-ron".into(),
                data: std::borrow::Cow::Borrowed(ep.level_ron.as_bytes()),
            })
            .map_err(mcap_err)?;
            self.attached.insert(ep.header.level_attachment.clone(), ());
        }
        ep.header.episode = index;
        ep.header.start_time_ns = t0;
        let mut sink = McapSink { path: &path, w: &mut *w, channels: &*ch, sequence: &mut self.sequence };
        let mut messages = EpisodeMessages::start(&ep.header, &mut sink)?;
        let mut last_t = t0;
        for s in &mut ep.steps {
            let t = step_time(t0, s.frames);
            last_t = t;
            messages.step(&mut sink, t, &ep.json[s.step.clone()], &ep.json[s.state.clone()], &ep.poses[s.poses.clone()], std::mem::take(&mut s.frame))?;
        }
        // The episode's last chunk is closed and everything handed to the file now: a kill
        // from here on loses nothing of it.
        w.flush().map_err(mcap_err)?;
        // The next episode starts after this one's last frame and the next reset's no-ops.
        self.time_ns = next_episode_time(last_t, ep.header.config.noops);
        self.episodes += 1;
        Ok(())
    }

    /// Writes the summary and index and closes the file. Episodes still waiting for an
    /// earlier one are written in order first. A deferred recorder that got no episode
    /// creates no file (one already at its path is left as it was).
    pub fn finish(&mut self) -> Result<(), RecordError> {
        let pending = std::mem::take(&mut self.pending);
        for (_, ep) in pending {
            self.write_encoded(ep)?;
        }
        if let Some((mut w, _)) = self.writer.take() {
            w.finish().map_err(|e| mcap_error(&self.path, e))?;
            let mut inner = w.into_inner();
            use std::io::Write;
            inner.flush().map_err(|error| RecordError::Io { path: self.path.clone(), error })?;
        }
        Ok(())
    }
}

/// Sha256 of a level's RON text, which names its attachment.
pub fn level_attachment_name(level_name: &str, ron_text: &str) -> String {
    format!("level/{level_name}-{}.ron", &crate::util::sha256_hex(ron_text.as_bytes())[..12])
}
