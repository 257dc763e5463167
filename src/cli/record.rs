//! `bge verify FILE.mcap` (a thin shell over [`crate::verify`]) and `bge render
//! FILE.mcap --episode K --out ep.gif`.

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
    /// The policy the recording says drove it (`random`, `expert` or the model): every
    /// recorded action must be the one it chooses, and a model's sha256 the one recorded.
    #[arg(long)]
    pub policy: Option<String>,
    /// The recording's actions were drawn from softmax(logits) (`bge eval --sample`).
    #[arg(long, requires = "policy")]
    pub sample: bool,
    /// The recording's actions were ε-greedy (`bge eval --epsilon E`).
    #[arg(long, value_name = "E", requires = "policy")]
    pub epsilon: Option<f32>,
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

pub fn run_verify(a: VerifyArgs) -> anyhow::Result<ExitCode> {
    let rec = Recording::open(&a.file)?;
    let mut check = match &a.policy {
        Some(p) => {
            let selection = crate::policy::Selection::from_flags(a.sample, a.epsilon).map_err(anyhow::Error::msg)?;
            let config = rec.episodes.first().map(|e| e.header.config.clone()).unwrap_or_default();
            let spec = crate::policy::PolicySpec::parse(p, selection);
            let (loaded, _) = spec.resolve(&config, None).with_context(|| format!("verifying {} against {p}", a.file.display()))?;
            Some(crate::verify::PolicyCheck::new(&loaded)?)
        }
        None => None,
    };
    match crate::verify::resimulate_with(&rec, check.as_mut())? {
        Ok(c) => {
            let actions = if check.is_some() { format!("; every one of {} actions is the policy's", c.actions) } else { String::new() };
            println!(
                "{}: identical: {} episodes, {} steps re-simulated bit for bit (reward, flags, every body's pose and velocity, every frame, every header field){actions}",
                a.file.display(),
                c.episodes,
                c.steps
            );
            let cut = rec.cut.as_deref().unwrap_or("the file ends early");
            if let (Some((k, steps)), true) = (c.cut_off, c.stopped) {
                eprintln!("note: {}: episode {k} was stopped by its recorder after step {steps} (its steps were re-simulated too)", a.file.display());
            } else if let Some((k, steps)) = c.cut_off {
                eprintln!("warning: {}: {cut}: episode {k} is cut off after step {steps} (its steps were re-simulated too)", a.file.display());
            } else if rec.truncated {
                eprintln!("warning: {}: {cut}: the cut is between episodes (every recorded episode was re-simulated)", a.file.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(diff) => {
            println!("{}: differs: {}", a.file.display(), crate::util::printable(&diff));
            Ok(ExitCode::from(1))
        }
    }
}

/// How many frames a view of an episode has.
fn frame_count(ep: &EpisodeRecord, view: RenderView) -> usize {
    match view {
        RenderView::Full => ep.states.len(),
        RenderView::Agent => ep.frames.len(),
    }
}

/// The side of a view's square frames, px.
fn frame_side(view: RenderView, scale: u32) -> u32 {
    match view {
        RenderView::Full => 800,
        RenderView::Agent => 84 * scale.max(1),
    }
}

/// Frame `k` of a view of an episode, as RGB (one frame at a time: rendering a long
/// episode needs the memory of one frame, not of all of them).
fn frame(ep: &EpisodeRecord, view: RenderView, scale: u32, k: usize, pm: &mut tiny_skia::Pixmap) -> anyhow::Result<Vec<u8>> {
    match view {
        RenderView::Full => {
            let scene = ep.scene(k).with_context(|| format!("state {k} lacks the gripper or the goal"))?;
            render_rgb(pm, &scene, View::Fixed);
            Ok(crate::observe::pixmap_rgb(pm))
        }
        RenderView::Agent => {
            let c = ep.header.config.frame_channels();
            let f = &ep.frames[k];
            if f.len() != 84 * 84 * c {
                bail!("observation frame {k} has {} bytes; the episode's config makes {} (84 × 84 × {c})", f.len(), 84 * 84 * c);
            }
            Ok(crate::observe::upscale_rgb(84, 84, c, f, scale))
        }
    }
}

/// Writes the episode as an animated GIF, streaming: one pass collects the exact palette
/// (the scene has a handful of flat colours: no quantisation), a second encodes frame by
/// frame into the output file.
fn write_gif(path: &Path, ep: &EpisodeRecord, view: RenderView, scale: u32, delay_cs: u16) -> anyhow::Result<usize> {
    let side = frame_side(view, scale);
    let n = frame_count(ep, view);
    let mut pm = tiny_skia::Pixmap::new(800, 800).context("pixmap")?;
    let mut palette: Vec<[u8; 3]> = Vec::new();
    for k in 0..n {
        let f = frame(ep, view, scale, k, &mut pm)?;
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
    let file = crate::util::AtomicFile::create(path).with_context(|| format!("writing {}", path.display()))?;
    let mut enc = gif::Encoder::new(file, side as u16, side as u16, &flat).context("GIF encoder")?;
    enc.set_repeat(gif::Repeat::Infinite).context("GIF repeat")?;
    for k in 0..n {
        let f = frame(ep, view, scale, k, &mut pm)?;
        let idx: Vec<u8> = f.chunks_exact(3).map(|p| palette.iter().position(|c| c == &[p[0], p[1], p[2]]).unwrap_or(0) as u8).collect();
        let mut g = gif::Frame::from_indexed_pixels(side as u16, side as u16, idx, None);
        g.delay = delay_cs;
        enc.write_frame(&g).with_context(|| format!("writing {}", path.display()))?;
    }
    let file = enc.into_inner().with_context(|| format!("writing {}", path.display()))?;
    file.commit().with_context(|| format!("writing {}", path.display()))?;
    Ok(n)
}

pub fn run_render(a: RenderArgs) -> anyhow::Result<ExitCode> {
    let rec = Recording::open(&a.file)?;
    if let Some(cut) = &rec.cut {
        eprintln!("warning: {}: {cut}", a.file.display());
    }
    let ep = rec.episode(a.episode)?;
    let n = frame_count(ep, a.view);
    if n == 0 {
        bail!("{}: episode {} has no frames", a.file.display(), a.episode);
    }
    let side = frame_side(a.view, a.scale);
    let context = || format!("{}: episode {}", a.file.display(), a.episode);
    let delay = ((ep.header.config.agent_act_repeat as f32 * 2.0).round() as u16).max(1);
    if a.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")) {
        write_gif(&a.out, ep, a.view, a.scale, delay).with_context(context)?;
        println!("wrote {} ({n} frames, {side} × {side})", a.out.display());
    } else {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        let mut pm = tiny_skia::Pixmap::new(800, 800).context("pixmap")?;
        for k in 0..n {
            let img = frame(ep, a.view, a.scale, k, &mut pm).with_context(context)?;
            let p = a.out.join(format!("frame_{k:04}.png"));
            let png = super::obs::png_bytes(side as usize, side as usize, 3, &img, 1)?;
            crate::util::write_atomic(&p, &png).with_context(|| format!("writing {}", p.display()))?;
        }
        println!("wrote {n} PNG frames to {}", a.out.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Renders every agent-view frame and the first full-view frames of an episode: the
/// fuzzer's check that what reading accepts also renders.
pub(crate) fn render_all(ep: &EpisodeRecord) -> anyhow::Result<()> {
    let mut pm = tiny_skia::Pixmap::new(800, 800).context("pixmap")?;
    for k in 0..frame_count(ep, RenderView::Agent) {
        frame(ep, RenderView::Agent, 1, k, &mut pm)?;
    }
    for k in 0..frame_count(ep, RenderView::Full).min(3) {
        frame(ep, RenderView::Full, 1, k, &mut pm)?;
    }
    Ok(())
}
