//! `bge verify FILE.mcap` and `bge render FILE.mcap --episode K --out ep.gif`.

use crate::env::Env;
use crate::level::Level;
use crate::observe::{View, render_rgb};
use crate::record::read::{EpisodeRecord, Recording};
use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// The recording.
    pub file: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RenderView {
    /// The 800 × 800 world frame.
    Full,
    /// The agent's recorded observation frames.
    Agent,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The recording.
    pub file: PathBuf,
    /// Episode index.
    #[arg(long, default_value_t = 0)]
    pub episode: usize,
    /// `NAME.gif` for an animated GIF, or a folder for a PNG sequence.
    #[arg(long)]
    pub out: PathBuf,
    /// What to draw.
    #[arg(long, value_enum, default_value_t = RenderView::Full)]
    pub view: RenderView,
    /// Upscale factor for the agent view.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=32))]
    pub scale: u32,
}

/// Re-simulates every episode of a recording from its level, seed and actions.
/// Returns `Ok(None)` when all are identical, else a description of the first difference.
pub fn verify(rec: &Recording) -> anyhow::Result<Option<String>> {
    for ep in &rec.episodes {
        let h = &ep.header;
        let k = h.episode;
        let text = rec.attachments.get(&h.level_attachment).with_context(|| format!("episode {k}: the level attachment {} is missing", h.level_attachment))?;
        let mut level = Level::parse(text, &PathBuf::from(format!("{}#{}", rec.path.display(), h.level_attachment)))?;
        level.config = h.config.clone();
        let Some(seed) = h.seed else {
            return Ok(Some(format!("episode {k}: reset without a seed; it cannot be re-simulated")));
        };
        let mut env = Env::new(level)?;
        if let Some(c) = h.curriculum {
            env.set_curriculum_state(c);
        }
        env.reset(Some(seed))?;
        for (i, (step, state)) in ep.steps.iter().zip(&ep.states).enumerate() {
            if i > 0 {
                let a = step.action.with_context(|| format!("episode {k}: step {i} has no action"))?;
                let r = env.step(a as i64)?;
                if r.reward.to_bits() != step.reward.to_bits() || r.terminated != step.terminated || r.truncated != step.truncated {
                    return Ok(Some(format!(
                        "episode {k}: step {i}: reward/flags differ: recorded {} {}/{}, re-simulated {} {}/{}",
                        step.reward, step.terminated, step.truncated, r.reward, r.terminated, r.truncated
                    )));
                }
            }
            let now = env.body_states();
            for (want, got) in state.bodies.iter().zip(&now) {
                let same = want.name == got.name
                    && want.pose.iter().zip(&got.pose).all(|(a, b)| a.to_bits() == b.to_bits())
                    && want.velocity.iter().zip(&got.velocity).all(|(a, b)| a.to_bits() == b.to_bits());
                if !same {
                    return Ok(Some(format!(
                        "episode {k}: step {i}: body `{}` differs: recorded pose {:?} velocity {:?}, re-simulated pose {:?} velocity {:?}",
                        want.name, want.pose, want.velocity, got.pose, got.velocity
                    )));
                }
            }
            if state.bodies.len() != now.len() {
                return Ok(Some(format!("episode {k}: step {i}: {} bodies recorded, {} re-simulated", state.bodies.len(), now.len())));
            }
        }
    }
    Ok(None)
}

pub fn run_verify(a: VerifyArgs) -> anyhow::Result<ExitCode> {
    let rec = Recording::open(&a.file)?;
    if rec.truncated {
        eprintln!("warning: {}: the file ends early; verifying its {} complete episodes", a.file.display(), rec.episodes.len());
    }
    let steps: usize = rec.episodes.iter().map(|e| e.steps.len().saturating_sub(1)).sum();
    match verify(&rec)? {
        None => {
            println!("{}: identical: {} episodes, {steps} steps re-simulated bit for bit", a.file.display(), rec.episodes.len());
            Ok(ExitCode::SUCCESS)
        }
        Some(diff) => {
            println!("{}: differs: {diff}", a.file.display());
            Ok(ExitCode::from(1))
        }
    }
}

/// Frames of an episode as RGB images `(width, height, pixels)`.
fn frames(ep: &EpisodeRecord, view: RenderView, scale: u32) -> anyhow::Result<(u32, u32, Vec<Vec<u8>>)> {
    match view {
        RenderView::Full => {
            let mut pm = tiny_skia::Pixmap::new(800, 800).context("pixmap")?;
            let mut out = Vec::new();
            for k in 0..ep.states.len() {
                let scene = ep.scene(k).context("a recorded state lacks the gripper or the goal")?;
                render_rgb(&mut pm, &scene, View::Fixed);
                out.push(pm.data().chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect());
            }
            Ok((800, 800, out))
        }
        RenderView::Agent => {
            let c = ep.header.config.frame_channels();
            let s = scale.max(1) as usize;
            let w = 84 * s;
            let out = ep
                .frames
                .iter()
                .map(|f| {
                    let mut img = vec![0u8; w * w * 3];
                    for y in 0..w {
                        for x in 0..w {
                            let i = (y / s) * 84 + x / s;
                            let rgb = if c == 1 { [f[i]; 3] } else { [f[3 * i], f[3 * i + 1], f[3 * i + 2]] };
                            img[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&rgb);
                        }
                    }
                    img
                })
                .collect();
            Ok((w as u32, w as u32, out))
        }
    }
}

fn write_gif(path: &Path, w: u32, h: u32, frames: &[Vec<u8>], delay_cs: u16) -> anyhow::Result<()> {
    // The scene has a handful of flat colours: an exact global palette, no quantisation.
    let mut palette: Vec<[u8; 3]> = Vec::new();
    for f in frames {
        for p in f.chunks_exact(3) {
            let c = [p[0], p[1], p[2]];
            if !palette.contains(&c) {
                palette.push(c);
                if palette.len() > 256 {
                    bail!("more than 256 colours in the episode: cannot write an exact GIF");
                }
            }
        }
    }
    let flat: Vec<u8> = palette.iter().flatten().copied().collect();
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w as u16, h as u16, &flat).context("GIF encoder")?;
        enc.set_repeat(gif::Repeat::Infinite).context("GIF repeat")?;
        for f in frames {
            let idx: Vec<u8> = f.chunks_exact(3).map(|p| palette.iter().position(|c| c == &[p[0], p[1], p[2]]).unwrap_or(0) as u8).collect();
            let mut frame = gif::Frame::from_indexed_pixels(w as u16, h as u16, idx, None);
            frame.delay = delay_cs;
            enc.write_frame(&frame).context("GIF frame")?;
        }
    }
    crate::util::write_atomic(path, &bytes).with_context(|| format!("writing {}", path.display()))
}

pub fn run_render(a: RenderArgs) -> anyhow::Result<ExitCode> {
    let rec = Recording::open(&a.file)?;
    let ep = rec.episode(a.episode)?;
    let (w, h, imgs) = frames(ep, a.view, a.scale)?;
    if imgs.is_empty() {
        bail!("{}: episode {} has no frames", a.file.display(), a.episode);
    }
    let delay = ((ep.header.config.agent_act_repeat as f32 * 2.0).round() as u16).max(1);
    if a.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")) {
        write_gif(&a.out, w, h, &imgs, delay)?;
        println!("wrote {} ({} frames, {w} × {h})", a.out.display(), imgs.len());
    } else {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        for (k, img) in imgs.iter().enumerate() {
            let p = a.out.join(format!("frame_{k:04}.png"));
            let png = super::obs::png_bytes(w as usize, h as usize, 3, img, 1)?;
            crate::util::write_atomic(&p, &png).with_context(|| format!("writing {}", p.display()))?;
        }
        println!("wrote {} PNG frames to {}", imgs.len(), a.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
