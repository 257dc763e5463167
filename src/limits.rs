//! The bounds on what a user can ask for: counts from the command line and the binding,
//! and the sizes of the files BGE reads. One place, so the messages, the CLI's value
//! parsers and the library's checks agree. Each bound is far above any real use and far
//! below what would exhaust this kind of machine (24 GiB): past it, the answer is a clear
//! error naming the bound, never an allocation abort.

/// Episodes per agent in one evaluation. Each keeps a result row (about 48 bytes) for the
/// report: 10 million rows are under 0.5 GiB.
pub const MAX_EPISODES: u64 = 10_000_000;
/// Environments one worker steps together (`--batch`).
pub const MAX_BATCH: u64 = 4096;
/// Worker threads (`--jobs`).
pub const MAX_JOBS: u64 = 1024;
/// Environments in one vector env (the binding's `num_envs`, `bge bench --vector`): each
/// holds its own ECS world (a few MB).
pub const MAX_VECTOR_ENVS: u64 = 4096;
/// Agent steps the expert's rollouts may look ahead (`set_expert_horizon`, `bge bench
/// --expert-horizon`): each decision replays up to 8 rollouts of this many steps.
pub const MAX_EXPERT_HORIZON: u64 = 10_000;
/// A level file, bytes (the shipped ones are under 1 KB; a layout of the most clutter
/// that fits is a few KB).
pub const MAX_LEVEL_BYTES: u64 = 16 << 20;
/// A model file, bytes (the shipped Nature-CNN policies are about 7 MB).
pub const MAX_MODEL_BYTES: u64 = 512 << 20;
/// A recording or another data file read whole, bytes.
pub const MAX_DATA_BYTES: u64 = 8 << 30;

/// A clap value parser for a count in `1..=max`.
pub fn count(max: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(1..=max)
}
