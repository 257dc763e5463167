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
/// What a recording's messages may decode to, as a multiple of the file's own size: zstd
/// lets a few hundred KB of crafted chunks decode to gigabytes (a decompression bomb), so
/// the reader counts what it keeps and refuses a file past this. BGE's own recordings decode
/// to about 19× their size (measured in `tests/it/harden.rs` on exp2's one repeated layout,
/// the most repetitive there is, and on exp3's random ones); the reader's count is at most
/// twice the decoded bytes, so the bound leaves a margin of more than 6×. A file under 1 MB
/// can then make a reader hold at most 256 MB.
pub const MAX_DECODED_RATIO: u64 = 256;
/// The decoded bytes every recording may hold, however small the file (so that a tiny
/// file's few episodes are never refused by the ratio alone).
pub const MIN_DECODED_BYTES: u64 = 32 << 20;

/// The decoded bytes a recording of `file_len` bytes may hold.
pub fn decoded_budget(file_len: u64) -> u64 {
    file_len.saturating_mul(MAX_DECODED_RATIO).max(MIN_DECODED_BYTES)
}

/// What one environment of a vector env holds, bytes: its ECS world with the physics, the
/// frame stack and its share of the observation buffers. Measured on default.ron (10
/// clutter items, the most of any shipped level) by `bge bench levels/default.ron --vector 1024`.
pub const ENV_BYTES: u64 = 1_300_000;
/// Past this many bytes, asking for a vector env warns of the memory it will take.
pub const ENV_MEMORY_WARNING: u64 = 1 << 30;

/// The memory the kernel says is available (`MemAvailable` of /proc/meminfo), bytes.
pub fn memory_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Whether `n` environments fit in memory: `Err` (with the numbers) when they need more
/// than is available, a warning when they need more than [`ENV_MEMORY_WARNING`].
pub fn check_env_memory(n: u64) -> Result<Option<String>, String> {
    let need = n.saturating_mul(ENV_BYTES);
    let gb = |b: u64| b as f64 / 1e9;
    if let Some(avail) = memory_available().filter(|&a| need > a) {
        return Err(format!(
            "{n} environments need about {:.1} GB ({:.1} MB each), and {:.1} GB of memory is available",
            gb(need),
            ENV_BYTES as f64 / 1e6,
            gb(avail)
        ));
    }
    Ok((need > ENV_MEMORY_WARNING).then(|| format!("{n} environments will take about {:.1} GB of memory ({:.1} MB each)", gb(need), ENV_BYTES as f64 / 1e6)))
}

/// A clap value parser for a count in `1..=max`.
pub fn count(max: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::<usize>::new().range(1..=max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_memory_warns_past_a_gigabyte_and_refuses_past_what_is_available() {
        assert_eq!(check_env_memory(16), Ok(None));
        let w = check_env_memory(4096).unwrap().expect("4,096 environments take more than 1 GiB");
        assert!(w.contains("4096 environments will take about 5.3 GB"), "{w}");
        let e = check_env_memory(u64::MAX / ENV_BYTES).unwrap_err();
        assert!(e.contains("GB of memory is available"), "{e}");
    }
}
