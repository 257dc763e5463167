//! # BGE — the Bidimensional Gripper Environment
//!
//! A Bevy ECS simulator for reinforcement-learning research on 2-D physics-based object
//! manipulation in clutter: a top-down gripper pushes a goal object onto a target among
//! clutter. The behaviour is specified in `docs/spec.md` (cited as "SPEC §N"); this crate is headless by default.
//!
//! | feature | what it adds |
//! |---|---|
//! | *(default)* | the headless simulator, ONNX policies (on ONNX Runtime, loaded at run time from `ORT_DYLIB_PATH`), batch evaluation, the CLI |
//! | `tract` | the pure-Rust tract backend, used when `ORT_DYLIB_PATH` is not set |
//! | `window` | the window tools (`bge replay`, `bge play`, `bge edit`) on Bevy's 2-D render stack and bevy_egui |
//! | `python` | the PyO3 module `bge._bge` of the Python package (built by maturin) |
//!
//! The pieces: [`level`] (RON levels) → [`env::Env`] (one headless Bevy app built from
//! [`plugin::SimPlugin`]: the systems of [`sim`], [`reward`] and [`observe`]) → [`eval`] (parallel batch evaluation
//! with the metrics of SPEC §9) driven by a [`policy`].
//!
//! Errors: the library's modules return typed errors that keep their causes (`#[source]`);
//! only [`cli`] and `window` — the commands the `bge` binary runs, the application layer —
//! use `anyhow`, to print an error once with its chain of causes.

pub mod alloc_count;
pub mod body;
pub mod cli;
pub mod config;
pub mod editor;
pub mod env;
pub mod eval;
pub mod level;
pub mod limits;
pub mod live;
pub mod observe;
pub mod plugin;
pub mod policy;
#[cfg(feature = "python")]
mod python;
pub mod record;
pub mod reward;
pub mod sim;
pub mod state;
pub mod util;
pub mod vector;
pub mod verify;
#[cfg(feature = "window")]
pub mod window;

/// Side of the world square, px: the bounds are [0, 800]².
pub const WORLD_SIZE: f32 = 800.0;

/// Physics frame length, s (SPEC §1: 50 frames per second of simulated time).
pub const DT: f32 = 1.0 / 50.0;

/// Whether a point lies in the world square [0, [`WORLD_SIZE`]]² (edges included): where a
/// body's centre must stay (SPEC §1) and where a layout may put one.
pub fn inside_world(x: f32, y: f32) -> bool {
    (0.0..=WORLD_SIZE).contains(&x) && (0.0..=WORLD_SIZE).contains(&y)
}

/// The names most users need.
pub mod prelude {
    pub use crate::config::{EnvConfig, GripperControl, Named, RewardFunc};
    pub use crate::env::{Env, EnvError, Info, StepResult};
    pub use crate::level::Level;
    pub use crate::sim::{Action, Outcome};
}
