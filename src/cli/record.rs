//! `bge verify FILE.mcap` (a thin shell over [`crate::verify`]) and `bge render
//! FILE.mcap --episode K --out ep.gif`.

use crate::observe::View;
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
    /// Side of the full view's frames, px (the world drawn at that size).
    #[arg(long, default_value_t = 800, value_parser = clap::value_parser!(u32).range(16..=4096))]
    pub side: u32,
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
            let mut actions = if check.is_some() { format!("; every one of {} actions is the policy's", c.actions) } else { String::new() };
            if c.frames_unchecked > 0 {
                actions += &format!(
                    "; the observation frames of {} of the episodes were not compared (drawn by another raster than this build's, or recorded before frames carried a raster stamp)",
                    c.frames_unchecked
                );
            }
            println!(
                "{}: identical: {} episodes, {} steps re-simulated bit for bit (reward, flags, every body's pose and velocity{}, every header field){actions}",
                a.file.display(),
                c.episodes,
                c.steps,
                if c.frames_unchecked == 0 { ", every observation frame" } else { "" }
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
fn frame_side(view: RenderView, scale: u32, side: u32) -> u32 {
    match view {
        RenderView::Full => side,
        RenderView::Agent => 84 * scale.max(1),
    }
}

/// The scene of state `k`.
fn scene(ep: &EpisodeRecord, k: usize) -> anyhow::Result<crate::observe::Scene> {
    ep.scene(k).with_context(|| format!("state {k} lacks the gripper or the goal"))
}

/// Recorded observation frame `k`, checked against the episode's config.
fn recorded(ep: &EpisodeRecord, k: usize) -> anyhow::Result<(&[u8], usize)> {
    let c = ep.header.config.frame_channels();
    let f = &ep.frames[k];
    if f.len() != 84 * 84 * c {
        bail!("observation frame {k} has {} bytes; the episode's config makes {} (84 × 84 × {c})", f.len(), 84 * 84 * c);
    }
    Ok((f, c))
}

/// Frame `k` of a view of an episode, as RGB (one frame at a time: rendering a long
/// episode needs the memory of one frame, not of all of them).
fn frame(ep: &EpisodeRecord, view: RenderView, scale: u32, side: u32, k: usize) -> anyhow::Result<Vec<u8>> {
    match view {
        RenderView::Full => Ok(crate::observe::rgb_frame(&scene(ep, k)?, View::Fixed, side as usize)),
        RenderView::Agent => {
            let (f, c) = recorded(ep, k)?;
            Ok(crate::observe::upscale_rgb(84, 84, c, f, scale))
        }
    }
}

/// An episode's frames as GIF palette indices, drawn once each.
///
/// The palette is exact and known before any frame is drawn: for the full view it is the
/// colours of the episode's scenes (a handful of flat colours: the scene is drawn straight
/// in palette indices); for the agent view, the 256 gray levels of gray frames or the
/// colours the recorded RGB frames hold (at most 256).
struct Indexed<'a> {
    ep: &'a EpisodeRecord,
    view: RenderView,
    scale: usize,
    side: usize,
    palette: Vec<[u8; 3]>,
    /// RGB agent frames: colour → index.
    lookup: std::collections::HashMap<[u8; 3], u8>,
}

impl<'a> Indexed<'a> {
    fn new(ep: &'a EpisodeRecord, view: RenderView, scale: u32, side: u32) -> anyhow::Result<Self> {
        let mut palette: Vec<[u8; 3]> = Vec::new();
        let mut lookup = std::collections::HashMap::new();
        let add = |palette: &mut Vec<[u8; 3]>, c: [u8; 3]| -> anyhow::Result<u8> {
            if let Some(i) = palette.iter().position(|p| *p == c) {
                return Ok(i as u8);
            }
            if palette.len() == 256 {
                bail!("more than 256 colours in the episode: cannot write an exact GIF");
            }
            palette.push(c);
            Ok((palette.len() - 1) as u8)
        };
        match view {
            RenderView::Full => {
                for k in 0..ep.states.len() {
                    let p = scene(ep, k)?.palette;
                    for c in [p.background, p.target, p.goal, p.clutter, p.gripper, p.border, p.out_of_world] {
                        add(&mut palette, c)?;
                    }
                }
            }
            RenderView::Agent if ep.header.config.frame_channels() == 1 => palette = (0..=255u8).map(|g| [g; 3]).collect(),
            RenderView::Agent => {
                for k in 0..ep.frames.len() {
                    for p in recorded(ep, k)?.0.chunks_exact(3) {
                        let c = [p[0], p[1], p[2]];
                        if let std::collections::hash_map::Entry::Vacant(slot) = lookup.entry(c) {
                            slot.insert(add(&mut palette, c)?);
                        }
                    }
                }
            }
        }
        Ok(Indexed { ep, view, scale: scale.max(1) as usize, side: frame_side(view, scale, side) as usize, palette, lookup })
    }

    /// Frame `k` as palette indices, `side × side`, into `out`.
    fn draw(&self, k: usize, out: &mut [u8]) -> anyhow::Result<()> {
        match self.view {
            RenderView::Full => {
                let scene = scene(self.ep, k)?;
                let index = |c: [u8; 3]| [self.palette.iter().position(|p| *p == c).unwrap_or(0) as u8, 0, 0];
                let mut f = crate::observe::Frame { data: out, side: self.side, layout: crate::observe::Layout::Planar(1) };
                crate::observe::render_with(&mut f, &scene, View::Fixed, &scene.palette.map(index));
            }
            RenderView::Agent => {
                let (f, c) = recorded(self.ep, k)?;
                let s = self.scale;
                for (y, row) in out.chunks_exact_mut(self.side).enumerate() {
                    for (x, px) in row.iter_mut().enumerate() {
                        let i = (y / s) * 84 + x / s;
                        *px = if c == 1 { f[i] } else { self.lookup.get(&[f[3 * i], f[3 * i + 1], f[3 * i + 2]]).copied().unwrap_or(0) };
                    }
                }
            }
        }
        Ok(())
    }
}

/// The smallest rectangle (left, top, width, height) holding every pixel where `a` and `b`
/// differ; `None` when they are equal.
fn changed(a: &[u8], b: &[u8], side: usize) -> Option<(usize, usize, usize, usize)> {
    let rows: Vec<usize> = (0..side).filter(|&y| a[y * side..(y + 1) * side] != b[y * side..(y + 1) * side]).collect();
    let (&top, &bottom) = (rows.first()?, rows.last()?);
    let (mut left, mut right) = (side, 0);
    for y in top..=bottom {
        let (ra, rb) = (&a[y * side..(y + 1) * side], &b[y * side..(y + 1) * side]);
        if let Some(l) = ra.iter().zip(rb).position(|(p, q)| p != q) {
            left = left.min(l);
            right = right.max(side - 1 - ra.iter().rev().zip(rb.iter().rev()).position(|(p, q)| p != q).unwrap_or(0));
        }
    }
    Some((left, top, right + 1 - left, bottom + 1 - top))
}

/// Writes the episode as an animated GIF, streaming: each frame is drawn once, in palette
/// indices, and only the rectangle that changed since the frame before is encoded (the
/// rest is kept from it).
fn write_gif(path: &Path, ep: &EpisodeRecord, view: RenderView, scale: u32, side: u32, delay_cs: u16) -> anyhow::Result<usize> {
    let ix = Indexed::new(ep, view, scale, side)?;
    let n = frame_count(ep, view);
    let side = ix.side;
    let flat: Vec<u8> = ix.palette.iter().flatten().copied().collect();
    let file = crate::util::AtomicFile::create(path).with_context(|| format!("writing {}", path.display()))?;
    let mut enc = gif::Encoder::new(file, side as u16, side as u16, &flat).context("GIF encoder")?;
    enc.set_repeat(gif::Repeat::Infinite).context("GIF repeat")?;
    let (mut prev, mut cur) = (vec![0u8; side * side], vec![0u8; side * side]);
    for k in 0..n {
        ix.draw(k, &mut cur)?;
        let (left, top, w, h) = if k == 0 { (0, 0, side, side) } else { changed(&prev, &cur, side).unwrap_or((0, 0, 1, 1)) };
        let mut buf = Vec::with_capacity(w * h);
        for y in top..top + h {
            buf.extend_from_slice(&cur[y * side + left..y * side + left + w]);
        }
        let mut g = gif::Frame::from_indexed_pixels(w as u16, h as u16, buf, None);
        (g.left, g.top, g.delay, g.dispose) = (left as u16, top as u16, delay_cs, gif::DisposalMethod::Keep);
        enc.write_frame(&g).with_context(|| format!("writing {}", path.display()))?;
        std::mem::swap(&mut prev, &mut cur);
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
    for p in &rec.problems {
        eprintln!("warning: {}: {} (bge verify refuses this file)", a.file.display(), crate::util::printable(p));
    }
    let ep = rec.episode(a.episode)?;
    let n = frame_count(ep, a.view);
    if n == 0 {
        bail!("{}: episode {} has no frames", a.file.display(), a.episode);
    }
    let side = frame_side(a.view, a.scale, a.side);
    let context = || format!("{}: episode {}", a.file.display(), a.episode);
    let delay = ((ep.header.config.agent_act_repeat as f32 * 2.0).round() as u16).max(1);
    if a.out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")) {
        write_gif(&a.out, ep, a.view, a.scale, a.side, delay).with_context(context)?;
        println!("wrote {} ({n} frames, {side} × {side})", a.out.display());
    } else {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        for k in 0..n {
            let img = frame(ep, a.view, a.scale, a.side, k).with_context(context)?;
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
    for k in 0..frame_count(ep, RenderView::Agent) {
        frame(ep, RenderView::Agent, 1, 800, k)?;
    }
    for k in 0..frame_count(ep, RenderView::Full).min(3) {
        frame(ep, RenderView::Full, 1, 800, k)?;
    }
    Ok(())
}

/// `bge replay FILE --live [ADDR] [--speed X]`: the recording streamed to a live view,
/// headless. It waits for a viewer to subscribe (and a second more, for the rest of its
/// subscriptions), plays from `--episode` to the end, and waits (at most 5 s) for what it
/// sent to be handed to the viewers' sockets.
pub fn run_replay_live(a: super::window::ReplayArgs) -> anyhow::Result<ExitCode> {
    let rec = crate::record::read::IndexedRecording::open(&a.file)?;
    if let Some(cut) = &rec.cut {
        eprintln!("warning: {}: {cut}", a.file.display());
    }
    if a.episode >= rec.episodes.len() {
        bail!("{}: no episode {}: the recording has {} (0..{})", a.file.display(), a.episode, rec.episodes.len(), rec.episodes.len());
    }
    let server = crate::live::serve(a.live.as_deref().unwrap_or(crate::live::DEFAULT_ADDR), a.live_rate)?;
    eprintln!("live: waiting for a viewer to subscribe");
    while !server.watched() {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_secs(1));
    eprintln!("live: playing {} from episode {} at {}x", a.file.display(), a.episode, a.speed);
    let (episodes, steps) = crate::live::stream_recording(&server, &rec, a.episode, a.speed)?;
    let t = std::time::Instant::now();
    while !server.drained() && t.elapsed() < std::time::Duration::from_secs(5) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    server.shutdown(std::time::Duration::from_secs(1));
    eprintln!("live: sent {steps} steps of {episodes} episodes");
    Ok(ExitCode::SUCCESS)
}
