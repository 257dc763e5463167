//! Watching live in Foxglove or Lichtblick: a WebSocket server speaking the Foxglove
//! WebSocket protocol (written here, over `tungstenite`), serving the channels and schemas
//! of a recording ([`Topic::ALL`], [`Topic::schema`]) with the messages of the one producer
//! recordings use too ([`EpisodeMessages`]): a recording and a live view are two sinks of
//! the same messages.
//!
//! - Subprotocols: `foxglove.websocket.v1` (what Lichtblick and `@foxglove/ws-protocol`
//!   clients offer) and `foxglove.sdk.v1` (the same protocol under the name the Foxglove
//!   app and the official SDKs use now; the `foxglove` crate's own server speaks only that
//!   one, which is why BGE does not use it). Channel advertisements carry their schemas
//!   inline: a JSON schema's text, or a protobuf `FileDescriptorSet` in base64.
//! - Never blocking the simulation: a message is handed to each subscribed viewer's queue,
//!   which holds at most [`QUEUE_PER_CHANNEL`] messages per channel (a newer one pushes the
//!   oldest of its channel out), and each viewer has a thread of its own that writes to its
//!   socket. A viewer that stops reading only loses messages; with no viewer subscribed to
//!   a channel nothing is even encoded for it ([`LiveServer::wants`]).
//! - At most [`MAX_VIEWERS`] viewers at once; the protocol has no authentication, so the
//!   server binds to loopback unless told otherwise.
//! - The newest `/bge/episode` and `/bge/scene` are kept and sent to a viewer when it
//!   subscribes to them, so one that connects mid-episode sees the scene at once.
//!
//! [`LiveFeed`] streams an [`Env`]'s episodes as they run (`bge eval --live`, `bge play
//! --live`), at most `rate` steps per second (newest wins: a step is sent when at least
//! 1/rate s has passed since the last one sent, the others are skipped).

use crate::env::Env;
use crate::record::{EpisodeMessages, EpisodeMsg, MessageSink, RecordError, StateMsg, StepMsg, Topic};
use crate::sim::StepRecord;
use std::collections::VecDeque;
use std::io::ErrorKind;
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tungstenite::Message;

/// Where `--live` serves without an address.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// `--live-rate`'s default: steps (so messages per per-step channel) per second.
pub const DEFAULT_RATE: f64 = 30.0;
/// Viewers connected at once; more are refused (HTTP 503).
pub const MAX_VIEWERS: usize = 16;
/// Messages a viewer's queue holds per channel.
pub const QUEUE_PER_CHANNEL: usize = 4;
/// The subprotocols the server accepts, preferred first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// How often a viewer's thread looks for new messages and for what its viewer sent.
const POLL: Duration = Duration::from_millis(5);
/// How long a WebSocket handshake may take.
const HANDSHAKE: Duration = Duration::from_secs(5);

/// The channel id of a topic (1-based, in [`Topic::ALL`]'s order).
fn channel_id(t: Topic) -> u32 {
    t.index() as u32 + 1
}

/// One message waiting for a viewer.
struct Queued {
    topic: Topic,
    log_time: u64,
    data: Arc<[u8]>,
}

/// A connected viewer: its subscriptions and its queue.
#[derive(Default)]
struct Viewer {
    /// Subscription id per topic.
    subs: [Option<u32>; 6],
    queue: VecDeque<Queued>,
    /// Messages pushed out of this viewer's queue by newer ones.
    dropped: u64,
}

impl Viewer {
    fn push(&mut self, m: Queued) {
        if self.queue.iter().filter(|q| q.topic == m.topic).count() >= QUEUE_PER_CHANNEL
            && let Some(k) = self.queue.iter().position(|q| q.topic == m.topic)
        {
            self.queue.remove(k);
            self.dropped += 1;
        }
        self.queue.push_back(m);
    }
}

struct Shared {
    server_info: String,
    advertise: String,
    viewers: Mutex<Vec<Arc<Mutex<Viewer>>>>,
    /// Subscriptions per topic over all viewers (read without a lock on every message).
    subscribed: [AtomicUsize; 6],
    connected: AtomicUsize,
    dropped: AtomicU64,
    /// The newest `/bge/episode` and `/bge/scene`.
    latched: Mutex<[Option<(u64, Arc<[u8]>)>; 2]>,
    stop: AtomicBool,
}

impl Shared {
    fn latch_slot(t: Topic) -> Option<usize> {
        match t {
            Topic::Episode => Some(0),
            Topic::Scene => Some(1),
            _ => None,
        }
    }
}

/// A running live-view server. Dropping it closes every connection.
pub struct LiveServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    rate: f64,
}

/// The live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The address does not parse or resolve.
    #[error("--live {0}: not an address (HOST:PORT, e.g. 127.0.0.1:8765)")]
    Address(String),
    /// The port could not be bound.
    #[error("--live {addr}: cannot listen: {error}")]
    Bind {
        /// The address.
        addr: String,
        /// The cause.
        error: std::io::Error,
    },
    /// A bad rate.
    #[error("--live-rate {0}: must be a number of steps per second in (0, 100000]")]
    Rate(f64),
}

/// Parses `--live`'s address: `HOST:PORT` (port 0: any free port).
pub fn parse_addr(text: &str) -> Result<SocketAddr, LiveError> {
    text.to_socket_addrs().ok().and_then(|mut a| a.next()).ok_or_else(|| LiveError::Address(text.to_owned()))
}

fn base64(data: &[u8]) -> String {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.encode(data)
}

/// The `advertise` message: every topic's channel with its schema inline.
fn advertise() -> String {
    let channels: Vec<serde_json::Value> = Topic::ALL
        .iter()
        .map(|&t| {
            let s = t.schema();
            let schema = if s.encoding == "protobuf" { base64(&s.data) } else { String::from_utf8_lossy(&s.data).into_owned() };
            serde_json::json!({
                "id": channel_id(t),
                "topic": t.name(),
                "encoding": t.message_encoding(),
                "schemaName": s.name,
                "schemaEncoding": s.encoding,
                "schema": schema,
            })
        })
        .collect();
    serde_json::json!({ "op": "advertise", "channels": channels }).to_string()
}

impl LiveServer {
    /// Listens on `addr` and serves in background threads; `rate` is what a [`LiveFeed`]
    /// on this server sends at most (steps per second).
    pub fn start(addr: &str, rate: f64) -> Result<LiveServer, LiveError> {
        if !(rate > 0.0 && rate <= 100_000.0) {
            return Err(LiveError::Rate(rate));
        }
        let sock = parse_addr(addr)?;
        let listener = TcpListener::bind(sock).map_err(|error| LiveError::Bind { addr: addr.to_owned(), error })?;
        let bound = listener.local_addr().map_err(|error| LiveError::Bind { addr: addr.to_owned(), error })?;
        listener.set_nonblocking(true).map_err(|error| LiveError::Bind { addr: addr.to_owned(), error })?;
        let session = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis()).unwrap_or(0);
        let server_info = serde_json::json!({
            "op": "serverInfo",
            "name": concat!("bge ", env!("CARGO_PKG_VERSION")),
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": {},
            "sessionId": session.to_string(),
        })
        .to_string();
        let shared = Arc::new(Shared {
            server_info,
            advertise: advertise(),
            viewers: Mutex::new(Vec::new()),
            subscribed: Default::default(),
            connected: AtomicUsize::new(0),
            dropped: AtomicU64::new(0),
            latched: Mutex::new([None, None]),
            stop: AtomicBool::new(false),
        });
        let s = shared.clone();
        std::thread::Builder::new()
            .name("bge-live-accept".into())
            .spawn(move || accept_loop(listener, s))
            .map_err(|error| LiveError::Bind { addr: addr.to_owned(), error })?;
        Ok(LiveServer { shared, addr: bound, rate })
    }

    /// The address it listens on (with the port chosen, for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL a viewer opens.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// Steps per second a [`LiveFeed`] sends at most.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// Viewers connected now.
    pub fn viewers(&self) -> usize {
        self.shared.connected.load(Ordering::Relaxed)
    }

    /// Whether a message on `topic` would go anywhere (a viewer subscribed to it, or it is
    /// kept for the next one).
    pub fn wants(&self, topic: Topic) -> bool {
        Shared::latch_slot(topic).is_some() || self.shared.subscribed[topic.index()].load(Ordering::Relaxed) > 0
    }

    /// Whether any viewer is subscribed to any channel.
    pub fn watched(&self) -> bool {
        self.shared.subscribed.iter().any(|s| s.load(Ordering::Relaxed) > 0)
    }

    /// Messages pushed out of viewers' queues by newer ones (slow viewers), so far.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
            + self.shared.viewers.lock().unwrap_or_else(|p| p.into_inner()).iter().map(|v| v.lock().map(|v| v.dropped).unwrap_or(0)).sum::<u64>()
    }

    /// Whether every viewer's queue is empty (what was sent has been handed to the sockets).
    pub fn drained(&self) -> bool {
        self.shared.viewers.lock().unwrap_or_else(|p| p.into_inner()).iter().all(|v| v.lock().map(|v| v.queue.is_empty()).unwrap_or(true))
    }

    /// Hands one message to every viewer subscribed to its topic.
    pub fn publish(&self, topic: Topic, log_time: u64, data: &[u8]) {
        if !self.wants(topic) {
            return;
        }
        let data: Arc<[u8]> = Arc::from(data);
        if let Some(k) = Shared::latch_slot(topic) {
            self.shared.latched.lock().unwrap_or_else(|p| p.into_inner())[k] = Some((log_time, data.clone()));
        }
        if self.shared.subscribed[topic.index()].load(Ordering::Relaxed) == 0 {
            return;
        }
        for v in self.shared.viewers.lock().unwrap_or_else(|p| p.into_inner()).iter() {
            let mut v = v.lock().unwrap_or_else(|p| p.into_inner());
            if v.subs[topic.index()].is_some() {
                v.push(Queued { topic, log_time, data: data.clone() });
            }
        }
    }
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer").field("addr", &self.addr).field("rate", &self.rate).field("viewers", &self.viewers()).finish()
    }
}

impl LiveServer {
    /// Closes every connection (a WebSocket close each viewer sees) and waits for them to be
    /// closed, at most `wait`.
    pub fn shutdown(&self, wait: Duration) {
        self.shared.stop.store(true, Ordering::SeqCst);
        let t = Instant::now();
        while self.viewers() > 0 && t.elapsed() < wait {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
    }
}

/// The server as a [`MessageSink`] (it never fails: a message nobody takes is dropped).
pub struct LiveSink<'a>(pub &'a LiveServer);

impl MessageSink for LiveSink<'_> {
    fn message(&mut self, topic: Topic, log_time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        self.0.publish(topic, log_time_ns, data);
        Ok(())
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                let s = shared.clone();
                // A viewer whose thread cannot start is just not served.
                let _ = std::thread::Builder::new().name("bge-live-viewer".into()).spawn(move || serve_viewer(stream, s));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock || e.kind() == ErrorKind::Interrupted => std::thread::sleep(Duration::from_millis(20)),
            // Out of file descriptors and the like: wait and try again.
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// The binary `Message Data` frame: opcode 1, subscription id, log time, payload.
fn message_data(sub: u32, log_time: u64, data: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(13 + data.len());
    f.push(1u8);
    f.extend_from_slice(&sub.to_le_bytes());
    f.extend_from_slice(&log_time.to_le_bytes());
    f.extend_from_slice(data);
    f
}

fn status(level: u8, message: &str) -> String {
    serde_json::json!({ "op": "status", "level": level, "message": message }).to_string()
}

type Ws = tungstenite::WebSocket<TcpStream>;

/// The WebSocket handshake, choosing a subprotocol the viewer offers (HTTP 400 when it
/// offers none of [`SUBPROTOCOLS`], 503 when [`MAX_VIEWERS`] are connected).
fn handshake(stream: TcpStream, shared: &Shared) -> Option<Ws> {
    use tungstenite::handshake::server::{ErrorResponse, Request, Response};
    stream.set_nonblocking(false).ok()?;
    stream.set_read_timeout(Some(HANDSHAKE)).ok()?;
    stream.set_write_timeout(Some(HANDSHAKE)).ok()?;
    let full = shared.connected.load(Ordering::SeqCst) >= MAX_VIEWERS;
    let refuse = |code: u16, why: &str| -> ErrorResponse {
        let mut r = ErrorResponse::new(Some(why.to_owned()));
        *r.status_mut() = tungstenite::http::StatusCode::from_u16(code).unwrap_or(tungstenite::http::StatusCode::BAD_REQUEST);
        r
    };
    let callback = |req: &Request, mut res: Response| -> Result<Response, ErrorResponse> {
        if full {
            return Err(refuse(503, "bge live view: too many viewers connected"));
        }
        let offered: Vec<String> = req
            .headers()
            .get_all("sec-websocket-protocol")
            .iter()
            .flat_map(|h| h.to_str().unwrap_or_default().split(',').map(|p| p.trim().to_owned()).collect::<Vec<_>>())
            .collect();
        let Some(chosen) = SUBPROTOCOLS.iter().copied().find(|p| offered.iter().any(|o| o == p)) else {
            return Err(refuse(400, "bge live view: offer the subprotocol foxglove.websocket.v1 or foxglove.sdk.v1"));
        };
        res.headers_mut().insert("sec-websocket-protocol", tungstenite::http::HeaderValue::from_static(chosen));
        Ok(res)
    };
    let config = tungstenite::protocol::WebSocketConfig::default()
        .write_buffer_size(0)
        .max_write_buffer_size(4 << 20)
        .max_message_size(Some(1 << 20))
        .max_frame_size(Some(1 << 20));
    let start = Instant::now();
    let mut result = tungstenite::accept_hdr_with_config(stream, callback, Some(config));
    loop {
        match result {
            Ok(ws) => return Some(ws),
            Err(tungstenite::HandshakeError::Interrupted(mid)) if start.elapsed() < HANDSHAKE => result = mid.handshake(),
            Err(_) => return None,
        }
    }
}

fn serve_viewer(stream: TcpStream, shared: Arc<Shared>) {
    let Some(mut ws) = handshake(stream, &shared) else { return };
    if ws.get_ref().set_read_timeout(Some(POLL)).is_err() || ws.get_ref().set_write_timeout(Some(POLL)).is_err() {
        return;
    }
    let viewer = Arc::new(Mutex::new(Viewer::default()));
    shared.connected.fetch_add(1, Ordering::SeqCst);
    shared.viewers.lock().unwrap_or_else(|p| p.into_inner()).push(viewer.clone());
    let _ = converse(&mut ws, &shared, &viewer);
    // Gone: its subscriptions no longer count.
    shared.viewers.lock().unwrap_or_else(|p| p.into_inner()).retain(|v| !Arc::ptr_eq(v, &viewer));
    let v = viewer.lock().unwrap_or_else(|p| p.into_inner());
    for (k, s) in v.subs.iter().enumerate() {
        if s.is_some() {
            shared.subscribed[k].fetch_sub(1, Ordering::SeqCst);
        }
    }
    shared.dropped.fetch_add(v.dropped, Ordering::Relaxed);
    shared.connected.fetch_sub(1, Ordering::SeqCst);
    let _ = ws.close(None);
    let _ = ws.flush();
}

/// Whether an error only means "not now" (a timeout on the socket).
fn would_block(e: &tungstenite::Error) -> bool {
    matches!(e, tungstenite::Error::Io(io) if matches!(io.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted))
}

/// Writes a message; a timeout leaves it in the WebSocket's buffer (sent by a later flush).
fn send(ws: &mut Ws, m: Message) -> Result<(), tungstenite::Error> {
    match ws.send(m) {
        Err(e) if would_block(&e) => Ok(()),
        r => r,
    }
}

/// The conversation with one viewer, until it leaves or the server stops.
fn converse(ws: &mut Ws, shared: &Shared, viewer: &Mutex<Viewer>) -> Result<(), tungstenite::Error> {
    send(ws, Message::text(shared.server_info.clone()))?;
    send(ws, Message::text(shared.advertise.clone()))?;
    let mut pending_flush = false;
    while !shared.stop.load(Ordering::SeqCst) {
        match ws.read() {
            Ok(Message::Text(t)) => handle_request(ws, shared, viewer, t.as_str())?,
            Ok(Message::Close(_)) => return Ok(()),
            Ok(_) => {}
            Err(e) if would_block(&e) => {}
            Err(e) => return Err(e),
        }
        if pending_flush {
            match ws.flush() {
                Ok(()) => pending_flush = false,
                Err(e) if would_block(&e) => continue, // the viewer is not reading: try again later
                Err(e) => return Err(e),
            }
        }
        // What is queued now (the queue keeps filling, newest first out of it, meanwhile).
        loop {
            let next = {
                let mut v = viewer.lock().unwrap_or_else(|p| p.into_inner());
                v.queue.pop_front().and_then(|m| Some((v.subs[m.topic.index()]?, m)))
            };
            let Some((sub, m)) = next else { break };
            match ws.write(Message::binary(message_data(sub, m.log_time, &m.data))) {
                Ok(()) => {}
                Err(e) if would_block(&e) => {
                    pending_flush = true;
                    break;
                }
                Err(e) => return Err(e),
            }
        }
        if !pending_flush {
            match ws.flush() {
                Ok(()) => {}
                Err(e) if would_block(&e) => pending_flush = true,
                Err(e) => return Err(e),
            }
        }
    }
    Ok(())
}

/// A request from a viewer: `subscribe` and `unsubscribe` are served; anything else gets a
/// warning status.
fn handle_request(ws: &mut Ws, shared: &Shared, viewer: &Mutex<Viewer>, text: &str) -> Result<(), tungstenite::Error> {
    let Ok(req) = serde_json::from_str::<serde_json::Value>(text) else {
        return send(ws, Message::text(status(2, "bge live view: a request that is not JSON")));
    };
    match req["op"].as_str() {
        Some("subscribe") => {
            let mut latched_now = Vec::new();
            {
                let mut v = viewer.lock().unwrap_or_else(|p| p.into_inner());
                for s in req["subscriptions"].as_array().into_iter().flatten() {
                    let (Some(id), Some(ch)) = (s["id"].as_u64(), s["channelId"].as_u64()) else { continue };
                    let Some(&topic) = Topic::ALL.iter().find(|t| channel_id(**t) as u64 == ch) else { continue };
                    let slot = &mut v.subs[topic.index()];
                    if slot.is_none() {
                        shared.subscribed[topic.index()].fetch_add(1, Ordering::SeqCst);
                    }
                    *slot = Some(id as u32);
                    if let Some(k) = Shared::latch_slot(topic) {
                        latched_now.push((topic, k));
                    }
                }
                let latched = shared.latched.lock().unwrap_or_else(|p| p.into_inner());
                for (topic, k) in latched_now {
                    if let Some((t, data)) = &latched[k] {
                        v.push(Queued { topic, log_time: *t, data: data.clone() });
                    }
                }
            }
            Ok(())
        }
        Some("unsubscribe") => {
            let mut v = viewer.lock().unwrap_or_else(|p| p.into_inner());
            for id in req["subscriptionIds"].as_array().into_iter().flatten().filter_map(|i| i.as_u64()) {
                for k in 0..6 {
                    if v.subs[k] == Some(id as u32) {
                        v.subs[k] = None;
                        shared.subscribed[k].fetch_sub(1, Ordering::SeqCst);
                    }
                }
            }
            let subs = v.subs;
            v.queue.retain(|m| subs[m.topic.index()].is_some());
            Ok(())
        }
        op => send(
            ws,
            Message::text(status(1, &format!("bge live view: {} is not supported (only subscribe and unsubscribe)", op.unwrap_or("a request without op")))),
        ),
    }
}

/// Starts a server for `--live ADDR` and says where on stderr (with a warning for an
/// address other viewers' machines can reach).
pub fn serve(addr: &str, rate: f64) -> Result<LiveServer, LiveError> {
    let server = LiveServer::start(addr, rate)?;
    if !server.addr().ip().is_loopback() {
        eprintln!(
            "warning: the live view listens on {}, reachable from other machines, and the Foxglove WebSocket protocol has no authentication: anyone who can connect sees the run",
            server.addr()
        );
    }
    eprintln!("live: serving {} (Foxglove or Lichtblick: open a Foxglove WebSocket connection to it)", server.url());
    Ok(server)
}

/// Newest wins: lets a step through when at least 1/rate s has passed since the last one.
#[derive(Debug, Clone)]
pub struct RateGate {
    interval: Duration,
    next: Option<Instant>,
}

impl RateGate {
    /// A gate for `rate` steps per second.
    pub fn new(rate: f64) -> RateGate {
        RateGate { interval: Duration::from_secs_f64(1.0 / rate.max(1e-3)), next: None }
    }

    /// Whether a step may be sent now (and if so, the next one not before 1/rate s).
    pub fn open(&mut self) -> bool {
        let now = Instant::now();
        if self.next.is_some_and(|n| now < n) {
            return false;
        }
        self.next = Some(now + self.interval);
        true
    }
}

/// An episode being streamed.
struct Streamed {
    header: EpisodeMsg,
    /// Made when its first step is sent (which sends the header and the scene).
    messages: Option<EpisodeMessages>,
    last_t: u64,
    finished: bool,
}

/// Streams one environment's episodes to a [`LiveServer`] as they run: call
/// [`LiveFeed::after_reset`] and [`LiveFeed::after_step`] (as for an
/// [`crate::record::EpisodeRecorder`]). An episode is streamed when a viewer is connected
/// at its reset; its steps at most at the server's rate; log times are simulated time,
/// episodes one after another as in a recording.
pub struct LiveFeed {
    server: Arc<LiveServer>,
    gate: RateGate,
    policy: String,
    policy_sha256: Option<String>,
    attachment: String,
    episode: Option<Streamed>,
    time_ns: u64,
    always: bool,
}

impl LiveFeed {
    /// A feed of `env`'s episodes, driven by `policy` (as a recording names it).
    pub fn new(server: Arc<LiveServer>, env: &Env, policy: &str, policy_sha256: Option<String>) -> LiveFeed {
        let attachment = crate::record::level_attachment_name(&env.level().name, &env.level().to_ron());
        LiveFeed { gate: RateGate::new(server.rate()), server, policy: policy.to_owned(), policy_sha256, attachment, episode: None, time_ns: 0, always: false }
    }

    /// Names what drives the episodes from the next reset on.
    pub fn set_policy(&mut self, policy: &str, policy_sha256: Option<String>) {
        self.policy = policy.to_owned();
        self.policy_sha256 = policy_sha256;
    }

    /// Streams every episode, connected viewer or not, its header and scene sent at its
    /// reset (so a viewer that connects mid-episode gets them at once): for what runs in
    /// real time (`bge play`), where the cost does not matter.
    pub fn always(mut self) -> LiveFeed {
        self.always = true;
        self
    }

    /// `env` was just reset (with `seed`) into episode `index`.
    pub fn after_reset(&mut self, env: &mut Env, index: u64, seed: Option<u64>) {
        if let Some(prev) = self.episode.take() {
            self.time_ns = crate::record::next_episode_time(prev.last_t, prev.header.config.noops);
        }
        if self.server.viewers() == 0 && !self.always {
            return;
        }
        let (mut header, _) = crate::record::header_at_reset(env, seed, &self.policy, self.policy_sha256.clone(), &self.attachment);
        header.episode = index;
        header.start_time_ns = self.time_ns;
        let messages = if self.always { EpisodeMessages::start(&header, &mut LiveSink(&self.server)).ok() } else { None };
        self.episode = Some(Streamed { header, messages, last_t: self.time_ns, finished: false });
        let record = env.last_record();
        self.send(env, &record);
    }

    /// `env` just took a step (its `record`).
    pub fn after_step(&mut self, env: &mut Env, record: &StepRecord) {
        let Some(ep) = self.episode.as_mut() else { return };
        if ep.finished {
            return;
        }
        ep.last_t = crate::record::step_time(ep.header.start_time_ns, record.frames);
        ep.finished = record.done();
        self.send(env, record);
    }

    fn send(&mut self, env: &mut Env, record: &StepRecord) {
        let Some(ep) = self.episode.as_mut() else { return };
        if !self.server.watched() || !self.gate.open() {
            return;
        }
        let mut sink = LiveSink(&self.server);
        if ep.messages.is_none() {
            // The live sink never fails.
            ep.messages = EpisodeMessages::start(&ep.header, &mut sink).ok();
        }
        let Some(messages) = ep.messages.as_mut() else { return };
        let t = crate::record::step_time(ep.header.start_time_ns, record.frames);
        let index = ep.header.episode;
        let step = serde_json::to_vec(&StepMsg { episode: index, record: *record }).unwrap_or_default();
        let bodies = env.body_states();
        let poses: Vec<[f32; 3]> = bodies.iter().map(|b| b.pose).collect();
        let state = serde_json::to_vec(&StateMsg { episode: index, step: record.step, bodies }).unwrap_or_default();
        let frame = if self.server.wants(Topic::Obs) { env.newest_frame() } else { Vec::new() };
        let _ = messages.step(&mut sink, t, &step, &state, &poses, frame);
    }
}

/// Streams episodes `from..` of a recording to `server` in real time divided by `speed`
/// (log times are the recording's), steps at most at the server's rate; returns the
/// episodes and steps sent. The messages are the producer's, from the recorded header,
/// steps, states and frames: the bytes a recording of the same run holds.
pub fn stream_recording(server: &LiveServer, rec: &crate::record::read::IndexedRecording, from: usize, speed: f64) -> Result<(usize, usize), RecordError> {
    let mut gate = RateGate::new(server.rate());
    let mut sink = LiveSink(server);
    let (mut episodes, mut sent) = (0, 0);
    let mut clock: Option<(Instant, u64)> = None;
    for k in from..rec.episodes.len() {
        let ep = rec.load(k)?;
        let h = &ep.header;
        let mut messages: Option<EpisodeMessages> = None;
        let n = ep.steps.len().min(ep.states.len()).min(ep.frames.len());
        for i in 0..n {
            let t = crate::record::step_time(h.start_time_ns, ep.steps[i].record.frames);
            let (wall0, t0) = *clock.get_or_insert((Instant::now(), t));
            let due = wall0 + Duration::from_secs_f64(t.saturating_sub(t0) as f64 / 1e9 / speed);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            if !gate.open() {
                continue;
            }
            if messages.is_none() {
                episodes += 1;
                messages = Some(EpisodeMessages::start(h, &mut sink)?);
            }
            let Some(m) = messages.as_mut() else { continue };
            let step = serde_json::to_vec(&ep.steps[i]).unwrap_or_default();
            let state = serde_json::to_vec(&ep.states[i]).unwrap_or_default();
            let poses: Vec<[f32; 3]> = ep.states[i].bodies.iter().map(|b| b.pose).collect();
            m.step(&mut sink, t, &step, &state, &poses, ep.frames[i].clone())?;
            sent += 1;
        }
    }
    Ok((episodes, sent))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tungstenite::client::IntoClientRequest;

    fn connect(
        server: &LiveServer,
        protocol: Option<&str>,
    ) -> Result<tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>, tungstenite::Error> {
        let mut req = server.url().into_client_request()?;
        if let Some(p) = protocol {
            req.headers_mut().insert("sec-websocket-protocol", tungstenite::http::HeaderValue::from_str(p).unwrap());
        }
        tungstenite::connect(req).map(|(ws, _)| ws)
    }

    fn text(ws: &mut tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>) -> serde_json::Value {
        match ws.read().unwrap() {
            Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
            m => panic!("not text: {m:?}"),
        }
    }

    #[test]
    fn a_viewers_queue_keeps_the_newest_per_channel() {
        let mut v = Viewer::default();
        let m = |topic, t| Queued { topic, log_time: t, data: Arc::from(&[][..]) };
        v.push(m(Topic::Episode, 0));
        for t in 1..=10 {
            v.push(m(Topic::Step, t));
        }
        assert_eq!(v.queue.len(), 1 + QUEUE_PER_CHANNEL);
        assert_eq!(v.dropped, 10 - QUEUE_PER_CHANNEL as u64);
        let steps: Vec<u64> = v.queue.iter().filter(|q| q.topic == Topic::Step).map(|q| q.log_time).collect();
        assert_eq!(steps, [7, 8, 9, 10]);
        assert_eq!(v.queue[0].topic, Topic::Episode, "another channel's message is not pushed out");
    }

    #[test]
    fn the_rate_gate_lets_the_first_through_then_waits() {
        let mut g = RateGate::new(10.0);
        assert!(g.open());
        assert!(!g.open());
        std::thread::sleep(Duration::from_millis(120));
        assert!(g.open());
    }

    #[test]
    fn bad_addresses_and_rates_are_refused() {
        assert!(LiveServer::start("nowhere", 30.0).unwrap_err().to_string().contains("--live nowhere: not an address"));
        assert!(LiveServer::start("127.0.0.1:0", 0.0).unwrap_err().to_string().contains("--live-rate 0"));
        let a = LiveServer::start("127.0.0.1:0", 30.0).unwrap();
        let taken = a.addr().to_string();
        assert!(LiveServer::start(&taken, 30.0).unwrap_err().to_string().contains("cannot listen"));
    }

    #[test]
    fn a_viewer_is_advertised_every_topic_and_gets_what_it_subscribed_to() {
        let server = LiveServer::start("127.0.0.1:0", 30.0).unwrap();
        // No subprotocol of the Foxglove protocol offered: refused.
        assert!(connect(&server, None).is_err());
        assert!(connect(&server, Some("chat")).is_err());
        let mut ws = connect(&server, Some("foxglove.websocket.v1")).unwrap();
        assert_eq!(text(&mut ws)["op"], "serverInfo");
        let adv = text(&mut ws);
        let channels = adv["channels"].as_array().unwrap();
        let topics: Vec<&str> = channels.iter().map(|c| c["topic"].as_str().unwrap()).collect();
        assert_eq!(topics, Topic::ALL.map(|t| t.name()));
        for (c, t) in channels.iter().zip(Topic::ALL) {
            let s = t.schema();
            assert_eq!(c["schemaName"], s.name.as_str());
            let data = c["schema"].as_str().unwrap();
            if t.message_encoding() == "protobuf" {
                use base64::Engine;
                assert_eq!(base64::engine::general_purpose::STANDARD.decode(data).unwrap(), &s.data[..]);
            } else {
                assert_eq!(data.as_bytes(), &s.data[..]);
            }
        }
        // Before any subscription nothing is wanted but what is kept for a new viewer.
        assert!(!server.watched() && !server.wants(Topic::Step) && server.wants(Topic::Scene));
        server.publish(Topic::Scene, 5, b"scene");
        let step = channel_id(Topic::Step);
        ws.send(Message::text(
            serde_json::json!({ "op": "subscribe", "subscriptions": [{ "id": 7, "channelId": step }, { "id": 8, "channelId": channel_id(Topic::Scene) }] })
                .to_string(),
        ))
        .unwrap();
        let t = Instant::now();
        while !server.wants(Topic::Step) && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(5));
        }
        server.publish(Topic::State, 9, b"not subscribed");
        server.publish(Topic::Step, 10, b"{\"step\":1}");
        let mut got = Vec::new();
        while got.len() < 2 {
            if let Message::Binary(b) = ws.read().unwrap() {
                got.push(b.to_vec());
            }
        }
        // The kept scene first (at its subscription), then the step.
        assert_eq!(got[0], message_data(8, 5, b"scene"));
        assert_eq!(got[1], message_data(7, 10, b"{\"step\":1}"));
        assert_eq!(&got[1][..13], &[1, 7, 0, 0, 0, 10, 0, 0, 0, 0, 0, 0, 0]);
        ws.send(Message::text(r#"{"op":"getParameters","parameterNames":[]}"#)).unwrap();
        let s = text(&mut ws);
        assert_eq!(s["op"], "status");
        assert!(s["message"].as_str().unwrap().contains("getParameters is not supported"));
        // Leaving takes its subscriptions away.
        ws.close(None).unwrap();
        let t = Instant::now();
        while server.viewers() > 0 && t.elapsed() < Duration::from_secs(5) {
            let _ = ws.read();
            std::thread::sleep(Duration::from_millis(5));
        }
        assert_eq!(server.viewers(), 0);
        assert!(!server.watched());
    }
}
