//! The window commands' arguments. The commands need the `window` cargo feature; a
//! headless build says so instead of running them ([`headless`]).

use std::path::PathBuf;
#[cfg(not(feature = "window"))]
use std::process::ExitCode;

/// `bge replay`'s arguments.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    pub file: PathBuf,
    /// Episode to open.
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// Step to open at.
    #[arg(long, default_value_t = 0)]
    pub step: usize,
    /// Start playing at once.
    #[arg(long)]
    pub play: bool,
    /// Start in the agent-centric view.
    #[arg(long)]
    pub agent_view: bool,
    /// Drive the window from a script of input events (see `bge::window::script`).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Stream the recording to a live view on ADDR (default 127.0.0.1:8765) instead of
    /// opening a window, for Foxglove or Lichtblick (a "Foxglove WebSocket" connection):
    /// from --episode on, in real time times --speed, starting when a viewer subscribes.
    /// The protocol has no authentication: an address other than loopback lets anyone who
    /// can reach it watch.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// The live view's playback speed (2: twice real time).
    #[arg(long, default_value_t = 1.0, requires = "live", value_parser = speed)]
    pub speed: f64,
    /// The live view's most steps per second; the newest step wins, the others are skipped.
    #[arg(long, value_name = "STEPS", default_value_t = crate::live::DEFAULT_RATE, requires = "live")]
    pub live_rate: f64,
}

/// A playback speed: a number in [0.01, 1000].
fn speed(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.01..=1000.0).contains(&x) => Ok(x),
        _ => Err(format!("{s}: a speed is a number from 0.01 to 1000")),
    }
}

/// `bge play`'s arguments.
#[derive(Debug, clap::Args)]
pub struct PlayArgs {
    /// The level file.
    pub level: PathBuf,
    /// `random` or an ONNX model; without it, the keyboard drives.
    #[arg(long)]
    pub policy: Option<String>,
    /// Sample actions from the policy's distribution instead of the greedy choice.
    #[arg(long)]
    pub sample: bool,
    /// Run seed: episode i is reset with the seed `bge eval --seed` gives it.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Config overrides, `key=value` (SPEC §7 keys).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Start paused.
    #[arg(long)]
    pub paused: bool,
    /// Start in the agent-centric view.
    #[arg(long)]
    pub agent_view: bool,
    /// Drive the window from a script of input events (see `bge::window::script`).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Record every episode played to this MCAP file, as `bge eval --record` does (the
    /// episode running at the quit is kept, cut off).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Also stream every episode to a live view on ADDR (default 127.0.0.1:8765), for
    /// Foxglove or Lichtblick (a "Foxglove WebSocket" connection). The protocol has no
    /// authentication: an address other than loopback lets anyone who can reach it watch.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<String>,
}

/// `bge edit`'s arguments.
#[derive(Debug, clap::Args)]
pub struct EditArgs {
    /// The level to open; without it, a new level starts from `levels/default.ron`.
    pub level: Option<PathBuf>,
    /// The template of a new level.
    #[arg(long, default_value = "levels/default.ron")]
    pub template: PathBuf,
    /// Drive the window from a script of input events (see `bge::window::script`).
    #[arg(long)]
    pub script: Option<PathBuf>,
    /// Record each test run to this MCAP file (the editor's "record to" field, preset):
    /// a new run replaces the file; stopping the run closes it (`bge verify` reads it).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
}

/// What a headless build says to a window command (exit code 2).
#[cfg(not(feature = "window"))]
pub fn headless(what: &str) -> anyhow::Result<ExitCode> {
    eprintln!("error: `bge {what}` opens a window, and this bge was built without one: rebuild with `cargo build --release --features window`");
    Ok(ExitCode::from(2))
}
