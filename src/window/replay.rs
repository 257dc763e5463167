//! `bge replay FILE.mcap`: scrub through recorded episodes. The table is drawn from the
//! recorded states (nothing is re-simulated); episodes are read on demand through the
//! MCAP chunk index, so opening and seeking stay fast on long files.
//!
//! Keys: Space play/pause · ←/→ one step (Shift: 10) · Home/End first/last step ·
//! ↑/↓ or PageUp/PageDown previous/next episode · +/- speed · V agent/world view ·
//! Q or Esc quit.

use super::script::{QuitRequested, Script};
use super::table::TableScene;
use super::{UiFocus, UiPass, base_app, plot, run_app, show_frame};
use crate::cli::window::ReplayArgs;
use crate::record::read::{EpisodeRecord, IndexedRecording};
use bevy::prelude::*;
use bevy_egui::{EguiPrimaryContextPass, egui};
use std::process::ExitCode;
use std::time::Instant;

const SPEEDS: [f32; 7] = [0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

/// The replay tool's state.
#[derive(Resource)]
pub struct Replay {
    rec: IndexedRecording,
    /// The episode shown.
    pub episode: usize,
    data: EpisodeRecord,
    /// The step shown.
    pub step: usize,
    playing: bool,
    speed: usize,
    accum: f32,
    load_ms: f64,
    error: Option<String>,
    obs_tex: Option<egui::TextureHandle>,
    stack_tex: Vec<Option<egui::TextureHandle>>,
    rewards: Vec<f32>,
    returns: Vec<f32>,
}

impl Replay {
    fn new(rec: IndexedRecording, episode: usize, step: usize) -> anyhow::Result<Replay> {
        let t = Instant::now();
        let (data, problems) = rec.load_checked(episode)?;
        warn_layout(&rec.path, &problems);
        let load_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut r = Replay {
            rec,
            episode,
            data,
            step: 0,
            playing: false,
            speed: 3,
            accum: 0.0,
            load_ms,
            error: None,
            obs_tex: None,
            stack_tex: Vec::new(),
            rewards: Vec::new(),
            returns: Vec::new(),
        };
        r.series();
        r.step = step.min(r.last());
        Ok(r)
    }

    fn series(&mut self) {
        self.rewards = self.data.steps.iter().map(|s| s.record.reward).collect();
        self.returns = self.data.steps.iter().map(|s| s.record.episode_return).collect();
    }

    fn last(&self) -> usize {
        self.data.steps.len().saturating_sub(1)
    }

    fn open_episode(&mut self, k: usize) {
        if k >= self.rec.episodes.len() || k == self.episode {
            return;
        }
        let t = Instant::now();
        match self.rec.load_checked(k) {
            Ok((d, problems)) => {
                warn_layout(&self.rec.path, &problems);
                self.data = d;
                self.episode = k;
                self.step = 0;
                self.accum = 0.0;
                self.load_ms = t.elapsed().as_secs_f64() * 1e3;
                self.error = None;
                self.series();
            }
            Err(e) => self.error = Some(e.to_string()),
        }
    }

    fn seek(&mut self, step: isize) {
        self.step = step.clamp(0, self.last() as isize) as usize;
    }

    /// Agent steps per second of simulated time.
    fn rate(&self) -> f32 {
        self.data.header.config.decisions_per_second()
    }
}

/// Warns of how a recording's messages are laid out wrong: it still replays, and `bge
/// verify` refuses it.
fn warn_layout(path: &std::path::Path, problems: &[String]) {
    for p in problems {
        eprintln!("warning: {}: {} (bge verify refuses this file)", path.display(), crate::util::printable(p));
    }
}

/// Opens the replay window.
pub fn run(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    let t = Instant::now();
    let rec = IndexedRecording::open(&a.file)?;
    let open_ms = t.elapsed().as_secs_f64() * 1e3;
    if a.episode >= rec.episodes.len() {
        anyhow::bail!("{}: no episode {}: the recording has {} (0..{})", a.file.display(), a.episode, rec.episodes.len(), rec.episodes.len());
    }
    if let Some(cut) = rec.cut.as_deref().filter(|_| rec.truncated) {
        eprintln!("warning: {}: {cut}; showing every complete chunk", a.file.display());
    }
    warn_layout(&a.file, &rec.problems);
    let script = a.script.as_deref().map(Script::load).transpose()?;
    let replay = Replay::new(rec, a.episode, a.step)?;
    super::check_display()?;
    eprintln!(
        "{}: {} episodes, opened in {open_ms:.1} ms; episode {} read in {:.1} ms",
        a.file.display(),
        replay.rec.episodes.len(),
        a.episode,
        replay.load_ms
    );
    let mut app = base_app(&format!("bge replay — {}", a.file.display()), script);
    app.insert_resource(Replay { playing: a.play, ..replay });
    app.world_mut().resource_mut::<TableScene>().agent_view = a.agent_view;
    app.add_systems(Update, (keys, tick, show_scene).chain());
    app.add_systems(Update, super::quit_on_request);
    app.add_systems(EguiPrimaryContextPass, ui);
    Ok(run_app(app))
}

fn keys(input: Res<ButtonInput<KeyCode>>, focus: Res<UiFocus>, mut r: ResMut<Replay>, mut table: ResMut<TableScene>, mut quit: ResMut<QuitRequested>) {
    if focus.keyboard {
        return;
    }
    let shift = input.any_pressed([KeyCode::ShiftLeft, KeyCode::ShiftRight]);
    let jump = if shift { 10 } else { 1 };
    let s = r.step as isize;
    if input.just_pressed(KeyCode::Space) {
        if !r.playing && r.step >= r.last() {
            r.step = 0;
        }
        r.playing = !r.playing;
    }
    if input.just_pressed(KeyCode::ArrowRight) {
        r.playing = false;
        r.seek(s + jump);
    }
    if input.just_pressed(KeyCode::ArrowLeft) {
        r.playing = false;
        r.seek(s - jump);
    }
    if input.just_pressed(KeyCode::Home) {
        r.seek(0);
    }
    if input.just_pressed(KeyCode::End) {
        r.seek(isize::MAX);
    }
    let e = r.episode;
    if input.any_just_pressed([KeyCode::ArrowDown, KeyCode::PageDown]) {
        r.open_episode(e + 1);
    }
    if input.any_just_pressed([KeyCode::ArrowUp, KeyCode::PageUp]) && e > 0 {
        r.open_episode(e - 1);
    }
    if input.just_pressed(KeyCode::Equal) {
        r.speed = (r.speed + 1).min(SPEEDS.len() - 1);
    }
    if input.just_pressed(KeyCode::Minus) {
        r.speed = r.speed.saturating_sub(1);
    }
    if input.just_pressed(KeyCode::KeyV) {
        table.agent_view = !table.agent_view;
    }
    if input.any_just_pressed([KeyCode::KeyQ, KeyCode::Escape]) {
        quit.0 = true;
    }
}

fn tick(time: Res<Time>, mut r: ResMut<Replay>) {
    if !r.playing {
        r.accum = 0.0;
        return;
    }
    let rate = r.rate() * SPEEDS[r.speed];
    r.accum += time.delta_secs() * rate;
    while r.accum >= 1.0 {
        r.accum -= 1.0;
        if r.step >= r.last() {
            r.playing = false;
            break;
        }
        r.step += 1;
    }
}

fn show_scene(r: Res<Replay>, mut table: ResMut<TableScene>) {
    if r.is_changed() || table.scene.is_none() {
        table.scene = r.data.scene(r.step);
    }
}

fn outcome_text(h: &crate::record::EpisodeMsg) -> String {
    crate::sim::Outcome::describe(h.outcome, h.left_world)
}

fn ui(mut r: ResMut<Replay>, mut table: ResMut<TableScene>, mut pass: UiPass) -> Result {
    let (ctx, mut root) = pass.begin("replay")?;
    let r = &mut *r;

    // Episodes.
    let left = egui::Panel::left("episodes")
        .resizable(true)
        .default_size(300.0)
        .show(&mut root, |ui| {
            ui.heading("Episodes");
            ui.label(format!("{} in {}", r.rec.episodes.len(), r.rec.path.display()));
            if r.rec.truncated {
                ui.colored_label(egui::Color32::YELLOW, "file ends early: complete chunks only");
            }
            ui.monospace("   # outcome      steps  return");
            ui.separator();
            let mut pick = None;
            egui::ScrollArea::vertical().show(ui, |ui| {
                for (i, h) in r.rec.episodes.iter().enumerate() {
                    let text = format!("{i:>4} {:<24}{:>4}{:>8.1}", outcome_text(h), h.steps, h.episode_return);
                    if ui.selectable_label(i == r.episode, egui::RichText::new(text).monospace()).clicked() {
                        pick = Some(i);
                    }
                }
            });
            if let Some(i) = pick {
                r.open_episode(i);
            }
        })
        .response
        .rect
        .width();

    // The agent's view and the plots.
    let right = egui::Panel::right("details")
        .resizable(true)
        .default_size(320.0)
        .show(&mut root, |ui| {
            let h = &r.data.header;
            ui.heading(format!("Episode {}", r.episode));
            ui.label(format!("level {} · seed {}", h.level, h.seed.map_or("none".into(), |s| s.to_string())));
            ui.label(format!("policy {}", h.policy));
            ui.label(format!("outcome {} · return {:.2}", outcome_text(h), h.episode_return));
            ui.label(format!("read through the MCAP index in {:.1} ms", r.load_ms));
            ui.separator();
            if let Some(s) = r.data.steps.get(r.step).map(|m| &m.record) {
                let action = match s.action {
                    None => "— (reset)".to_string(),
                    Some(a) => format!("{a} {}", crate::sim::Action::from_index(a as i64).map_or("?", |x| x.name())),
                };
                egui::Grid::new("step").num_columns(2).show(ui, |ui| {
                    ui.label("action");
                    ui.label(action);
                    ui.end_row();
                    ui.label("reward");
                    ui.label(format!("{:.4}", s.reward));
                    ui.end_row();
                    ui.label("return");
                    ui.label(format!("{:.4}", s.episode_return));
                    ui.end_row();
                    ui.label("d_gg / d_gt");
                    ui.label(format!("{:.1} / {:.1}", s.d_gg, s.d_gt));
                    ui.end_row();
                    ui.label("flags");
                    ui.label(format!(
                        "{}{}{}{}",
                        if s.success { "success " } else { "" },
                        if s.failure { "failure " } else { "" },
                        if s.truncated { "truncated " } else { "" },
                        if !(s.success || s.failure || s.truncated) { "—" } else { "" }
                    ));
                    ui.end_row();
                });
            }
            ui.separator();
            ui.label("Agent's observation (newest frame)");
            let channels = r.data.header.config.frame_channels();
            let img = r.data.frames.get(r.step).and_then(|f| super::color_image(f, channels));
            show_frame(ui, &mut r.obs_tex, "replay-obs", img, 252.0);
            // The whole stack the policy saw at this step, oldest first: the newest frames
            // of the last `agent_history_len` steps (step 0's copies at the start).
            let h = r.data.header.config.agent_history_len as usize;
            let stack: Vec<egui::ColorImage> =
                (0..h).filter_map(|j| r.data.frames.get((r.step + j + 1).saturating_sub(h)).and_then(|f| super::color_image(f, channels))).collect();
            ui.label(format!("the stack of {h} frames, oldest first"));
            super::show_stack(ui, &mut r.stack_tex, "replay-stack", stack);
            ui.separator();
            if let Some(k) = plot(ui, "reward", &r.rewards, r.step, egui::Color32::from_rgb(120, 200, 255)) {
                r.playing = false;
                r.step = k;
            }
            if let Some(k) = plot(ui, "return", &r.returns, r.step, egui::Color32::from_rgb(255, 200, 90)) {
                r.playing = false;
                r.step = k;
            }
        })
        .response
        .rect
        .width();

    // Timeline and transport.
    let bottom = egui::Panel::bottom("timeline")
        .show(&mut root, |ui| {
            ui.add_space(4.0);
            let last = r.last();
            ui.horizontal(|ui| {
                if ui.button("⏮").on_hover_text("first step (Home)").clicked() {
                    r.seek(0);
                }
                if ui.button("◀").on_hover_text("step back (Left, Shift: 10)").clicked() {
                    r.playing = false;
                    r.seek(r.step as isize - 1);
                }
                let label = if r.playing { "⏸ pause" } else { "▶ play" };
                if ui.button(label).on_hover_text("Space").clicked() {
                    r.playing = !r.playing;
                }
                if ui.button("▶").on_hover_text("step forward (Right, Shift: 10)").clicked() {
                    r.playing = false;
                    r.seek(r.step as isize + 1);
                }
                if ui.button("⏭").on_hover_text("last step (End)").clicked() {
                    r.seek(isize::MAX);
                }
                ui.separator();
                egui::ComboBox::from_label("speed (+/-)").selected_text(format!("{}×", SPEEDS[r.speed])).show_ui(ui, |ui| {
                    for (i, s) in SPEEDS.iter().enumerate() {
                        ui.selectable_value(&mut r.speed, i, format!("{s}×"));
                    }
                });
                ui.separator();
                ui.checkbox(&mut table.agent_view, "agent view (V)");
                ui.separator();
                ui.label(format!("step {} / {last} · t = {:.2} s", r.step, r.step as f32 / r.rate()));
            });
            let mut step = r.step;
            let w = ui.available_width();
            ui.spacing_mut().slider_width = (w - 80.0).max(100.0);
            if ui.add(egui::Slider::new(&mut step, 0..=last).text("step")).changed() {
                r.playing = false;
                r.step = step;
            }
            if let Some(e) = &r.error {
                ui.colored_label(egui::Color32::LIGHT_RED, e);
            }
            ui.label(egui::RichText::new("Space play/pause · Left/Right step (Shift: 10) · Home/End · Up/Down episode · +/- speed · V view · Q quit").small());
            ui.add_space(4.0);
        })
        .response
        .rect
        .height();

    pass.end(&ctx, left, right, 0.0, bottom);
    Ok(())
}
