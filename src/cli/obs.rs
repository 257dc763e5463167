//! `bge obs LEVEL --seed S --out DIR`: what the agent sees, as PNGs.

use crate::env::Env;
use crate::eval::action_rng;
use anyhow::Context;
use clap::Args;
use rand::Rng;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct ObsArgs {
    /// The level file.
    pub level: PathBuf,
    /// Reset seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Random steps to take after the reset before writing.
    #[arg(long, default_value_t = 0)]
    pub steps: u32,
    /// Upscale factor for the observation PNGs (1 writes them at 84 × 84).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=32))]
    pub scale: u32,
    /// Config overrides, `key=value`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Encodes an RGB or gray image as PNG bytes, upscaled by nearest neighbour.
pub fn png_bytes(w: usize, h: usize, channels: usize, data: &[u8], scale: u32) -> anyhow::Result<Vec<u8>> {
    let s = scale.max(1) as usize;
    let rgb = crate::observe::upscale_rgb(w, h, channels, data, scale);
    crate::observe::png_rgb(w * s, h * s, &rgb).context("encoding PNG")
}

fn write(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::util::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn run(a: ObsArgs) -> anyhow::Result<ExitCode> {
    let level = super::load_level(&a.level, &a.set)?;
    let mut env = Env::new(level)?;
    env.reset(Some(a.seed))?;
    let mut rng = action_rng(a.seed);
    for _ in 0..a.steps {
        if env.needs_reset() {
            break;
        }
        env.step(rng.random_range(0..4))?;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let full = env.render().context("no scene to render")?;
    write(&a.out.join("full.png"), &png_bytes(800, 800, 3, &full, 1)?)?;
    let c = env.config().frame_channels();
    let frames = env.config().agent_history_len as usize;
    let obs = env.observation().to_vec();
    for k in 0..frames {
        let img = crate::observe::frame_image(&obs, k, c);
        write(&a.out.join(format!("obs_{k}.png")), &png_bytes(84, 84, c, &img, a.scale)?)?;
    }
    println!("wrote full.png and {frames} observation frames (oldest first) to {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
