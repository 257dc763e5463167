//! An environment stepped in real time (`bge play` and the editor's test run), driven by
//! the keyboard, a random agent or an ONNX policy. Episode `i` is reset with the seed
//! `bge eval --seed S` gives episode `i`, and the agent's action stream is the one
//! `bge eval` uses, so what is watched here is what evaluation measures.
//!
//! Keys: ↑/W forward · ↓/S backward · ←/A turn left · →/D turn right (keyboard driving:
//! the world advances one agent step per key press, repeating while it is held) ·
//! Space pause · N single step · R reset · Tab keyboard ↔ agent · V agent/world view ·
//! +/- speed.

use crate::env::{Env, StepResult};
use crate::eval::action_rng;
use crate::level::Level;
use crate::observe::Scene;
use crate::policy::{Policy, PolicySpec};
use crate::record::{EpisodeRecorder, Recorder};
use crate::util::episode_seed;
use bevy::prelude::*;
use bevy_egui::egui;
use rand_chacha::ChaCha8Rng;

const SPEEDS: [f32; 6] = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0];

/// A live episode and what drives it.
pub struct Live {
    env: Env,
    agent: Option<Agent>,
    /// The keyboard drives (else the agent does).
    pub keyboard: bool,
    rng: ChaCha8Rng,
    /// The agent's memory of this environment (the expert's loop memory).
    memory: crate::policy::Memory,
    run_seed: u64,
    episode: u64,
    /// Paused (agent driving).
    pub paused: bool,
    speed: usize,
    accum: f32,
    held_for: f32,
    last: Option<StepResult>,
    last_action: Option<u8>,
    ended_for: f32,
    rewards: Vec<f32>,
    returns: Vec<f32>,
    /// Finished episodes: (outcome, steps, return).
    pub history: Vec<(String, u32, f32)>,
    obs_tex: Option<egui::TextureHandle>,
    stack_tex: Vec<Option<egui::TextureHandle>>,
    error: Option<String>,
    recording: Option<LiveRecording>,
    feed: Option<crate::live::LiveFeed>,
}

/// A loaded policy and its names.
pub struct Agent {
    policy: Box<dyn Policy>,
    /// Shown in the panel ([`PolicySpec::label`]).
    label: String,
    /// What a recording names it: `random`, `expert` or the model's path, and its sha256.
    identity: (String, Option<String>),
}

/// Every episode played, written to an MCAP file as `bge eval --record` writes them (so
/// `bge verify` re-simulates and `bge replay` opens them).
struct LiveRecording {
    episodes: EpisodeRecorder,
    file: Recorder,
    written: u64,
}

impl LiveRecording {
    /// Writes the episode the recorder has finished, if any.
    fn flush(&mut self) -> Result<(), crate::record::RecordError> {
        if let Some(ep) = self.episodes.take_finished() {
            self.file.submit(self.written, ep)?;
            self.written += 1;
        }
        Ok(())
    }
}

impl Live {
    /// A live environment for a level, driven by `agent` (or the keyboard when `None`).
    pub fn new(level: Level, agent: Option<&PolicySpec>, seed: u64) -> anyhow::Result<Live> {
        let agent = agent.map(|s| Live::load_agent(s, &level)).transpose()?;
        Live::with_agent(level, agent, seed)
    }

    /// Loads a policy and checks it against a level (warnings go to stderr).
    pub fn load_agent(spec: &PolicySpec, level: &Level) -> anyhow::Result<Agent> {
        let (loaded, warnings) = spec.resolve(&level.config, Some(&level.name))?;
        for w in warnings {
            eprintln!("warning: {w}");
        }
        Ok(Agent { policy: loaded.instantiate()?, label: loaded.label(), identity: loaded.identity() })
    }

    /// A live environment driven by an already loaded agent (or the keyboard).
    pub fn with_agent(level: Level, agent: Option<Agent>, seed: u64) -> anyhow::Result<Live> {
        let env = Env::new(level)?;
        let keyboard = agent.is_none();
        let mut live = Live {
            env,
            agent,
            keyboard,
            rng: action_rng(0),
            memory: crate::policy::Memory::default(),
            run_seed: seed,
            episode: 0,
            paused: false,
            speed: 2,
            accum: 0.0,
            held_for: 0.0,
            last: None,
            last_action: None,
            ended_for: 0.0,
            rewards: Vec::new(),
            returns: Vec::new(),
            history: Vec::new(),
            obs_tex: None,
            stack_tex: Vec::new(),
            error: None,
            recording: None,
            feed: None,
        };
        live.reset()?;
        Ok(live)
    }

    /// Records every episode from the current one on to `path` (MCAP). The running
    /// episode restarts so that its recording is whole.
    pub fn record_to(&mut self, path: &std::path::Path) -> anyhow::Result<()> {
        let file = Recorder::create(path)?;
        let (name, sha) = self.driver();
        let episodes = EpisodeRecorder::new(&self.env, &name, sha);
        self.recording = Some(LiveRecording { episodes, file, written: 0 });
        self.reset()
    }

    /// Streams every episode from the current one on to a live view (`bge play --live`);
    /// the running episode restarts so that the view has it whole.
    pub fn live_to(&mut self, server: std::sync::Arc<crate::live::LiveServer>) -> anyhow::Result<()> {
        let (name, sha) = self.driver();
        self.feed = Some(crate::live::LiveFeed::new(server, &self.env, &name, sha).always());
        self.reset()
    }

    /// Writes what is still buffered (the running episode, cut off) and closes the
    /// recording; returns the file and the episodes it holds. Also done on drop.
    pub fn finish_recording(&mut self) -> Option<Result<(std::path::PathBuf, u64), crate::record::RecordError>> {
        let mut rec = self.recording.take()?;
        let result = (|| {
            rec.flush()?;
            // The running episode, cut off, unless it has not taken a step yet.
            if let Some(ep) = rec.episodes.take_partial().filter(|ep| ep.steps.len() > 1) {
                rec.file.submit(rec.written, ep)?;
                rec.written += 1;
            }
            rec.file.finish()?;
            Ok((rec.file.path().to_owned(), rec.written))
        })();
        Some(result)
    }

    /// What drives now, as a recording names it: the agent (and its model's sha256) or
    /// `keyboard`.
    fn driver(&self) -> (String, Option<String>) {
        match &self.agent {
            Some(a) if !self.keyboard => a.identity.clone(),
            _ => ("keyboard".into(), None),
        }
    }

    /// Starts the next episode.
    pub fn reset(&mut self) -> anyhow::Result<()> {
        let seed = episode_seed(self.run_seed, self.episode);
        let info = self.env.reset(Some(seed))?;
        let (name, sha) = self.driver();
        if let Some(rec) = &mut self.recording {
            rec.episodes.set_policy(&name, sha.clone());
            rec.episodes.after_reset(&mut self.env, Some(seed));
            rec.flush()?;
        }
        if let Some(feed) = &mut self.feed {
            feed.set_policy(&name, sha);
            feed.after_reset(&mut self.env, self.episode, Some(seed));
        }
        self.rng = action_rng(seed);
        self.last = None;
        self.last_action = None;
        self.ended_for = 0.0;
        self.rewards = vec![0.0];
        self.returns = vec![info.episode_return];
        Ok(())
    }

    /// The scene now.
    pub fn scene(&mut self) -> Option<Scene> {
        self.env.scene()
    }

    fn done(&self) -> bool {
        self.last.as_ref().is_some_and(|r| r.record.done())
    }

    fn step(&mut self, action: u8) {
        match self.env.step(action as i64) {
            Ok(r) => {
                if let Some(feed) = &mut self.feed {
                    feed.after_step(&mut self.env, &r.record);
                }
                if let Some(rec) = &mut self.recording {
                    rec.episodes.after_step(&mut self.env, &r.record);
                    if let Err(e) = rec.flush() {
                        self.error = Some(e.to_string());
                    }
                }
                self.rewards.push(r.record.reward);
                self.returns.push(r.info.episode_return);
                if r.record.done() {
                    let text = crate::sim::Outcome::describe(self.env.episode().outcome, r.info.left_world);
                    self.history.push((text, r.info.steps, r.info.episode_return));
                }
                self.last = Some(r);
                self.last_action = Some(action);
            }
            Err(e) => self.error = Some(e.to_string()),
        }
    }

    fn agent_action(&mut self) -> Option<u8> {
        let p = &mut self.agent.as_mut()?.policy;
        let mut out = Vec::with_capacity(1);
        let member = crate::policy::Member { env: &self.env, rng: &mut self.rng, memory: &mut self.memory };
        match p.act(&mut [member], &mut out) {
            Ok(()) => out.first().copied(),
            Err(e) => {
                self.error = Some(e.to_string());
                self.paused = true;
                None
            }
        }
    }

    fn next_episode(&mut self) {
        self.episode += 1;
        if let Err(e) = self.reset() {
            self.error = Some(e.to_string());
        }
    }

    /// Advances by the frame's time: keyboard actions, the agent at its decision rate,
    /// and the next episode a second after one ends.
    pub fn update(&mut self, dt: f32, keys: &ButtonInput<KeyCode>, typing: bool) {
        let rate = self.env.config().decisions_per_second();
        if !typing {
            if keys.just_pressed(KeyCode::KeyR) {
                if self.last.is_some() && !self.done() {
                    self.history.push(("reset".into(), self.env.info().steps, self.env.info().episode_return));
                }
                self.next_episode();
                return;
            }
            if keys.just_pressed(KeyCode::Tab) && self.agent.is_some() {
                self.keyboard = !self.keyboard;
            }
            if keys.just_pressed(KeyCode::Space) {
                self.paused = !self.paused;
            }
            if keys.just_pressed(KeyCode::Equal) {
                self.speed = (self.speed + 1).min(SPEEDS.len() - 1);
            }
            if keys.just_pressed(KeyCode::Minus) {
                self.speed = self.speed.saturating_sub(1);
            }
        }
        if self.done() {
            self.ended_for += dt;
            if self.ended_for >= 1.0 / SPEEDS[self.speed] && !self.paused {
                self.next_episode();
            }
            return;
        }
        if self.keyboard {
            if typing {
                return;
            }
            let bindings = [
                (0u8, [KeyCode::ArrowUp, KeyCode::KeyW]),
                (1, [KeyCode::ArrowDown, KeyCode::KeyS]),
                (2, [KeyCode::ArrowLeft, KeyCode::KeyA]),
                (3, [KeyCode::ArrowRight, KeyCode::KeyD]),
            ];
            let pressed = bindings.iter().find(|(_, k)| keys.any_just_pressed(*k)).map(|b| b.0);
            let held = bindings.iter().find(|(_, k)| keys.any_pressed(*k)).map(|b| b.0);
            if let Some(a) = pressed {
                self.held_for = 0.0;
                self.step(a);
            } else if let Some(a) = held {
                // Held keys repeat at the agent's decision rate, after a short delay.
                self.held_for += dt;
                if self.held_for >= 0.25 {
                    self.accum += dt * rate * SPEEDS[self.speed];
                    while self.accum >= 1.0 && !self.done() {
                        self.accum -= 1.0;
                        self.step(a);
                    }
                }
            } else {
                self.held_for = 0.0;
                self.accum = 0.0;
            }
            return;
        }
        let single = !typing && keys.just_pressed(KeyCode::KeyN);
        if self.paused && !single {
            self.accum = 0.0;
            return;
        }
        let n = if single {
            1
        } else {
            self.accum += dt * rate * SPEEDS[self.speed];
            let n = self.accum.floor() as usize;
            self.accum -= n as f32;
            n.min(8)
        };
        for _ in 0..n {
            if self.done() {
                break;
            }
            if let Some(a) = self.agent_action() {
                self.step(a);
            }
        }
    }

    /// The side panel: driver, episode, step, observation, plots.
    pub fn panel(&mut self, ui: &mut egui::Ui, agent_view: &mut bool) {
        let info = self.env.info();
        ui.heading(format!("Episode {} · seed {}", self.episode, self.env.episode_seed().map_or("—".into(), |s| s.to_string())));
        ui.horizontal(|ui| {
            ui.label("driver:");
            let agent = self.agent.as_ref().map(|a| a.label.clone());
            ui.selectable_value(&mut self.keyboard, true, "keyboard");
            if let Some(name) = agent {
                ui.selectable_value(&mut self.keyboard, false, name);
            }
        });
        ui.horizontal(|ui| {
            if ui.button(if self.paused { "▶ resume" } else { "⏸ pause" }).on_hover_text("Space").clicked() {
                self.paused = !self.paused;
            }
            if ui.button("reset").on_hover_text("R").clicked() {
                self.next_episode();
            }
            egui::ComboBox::from_id_salt("live-speed").selected_text(format!("{}×", SPEEDS[self.speed])).show_ui(ui, |ui| {
                for (i, s) in SPEEDS.iter().enumerate() {
                    ui.selectable_value(&mut self.speed, i, format!("{s}×"));
                }
            });
        });
        ui.checkbox(agent_view, "agent view (V)");
        ui.separator();
        egui::Grid::new("live-step").num_columns(2).show(ui, |ui| {
            ui.label("step");
            ui.label(format!("{} / {}", info.steps, self.env.config().max_timesteps));
            ui.end_row();
            ui.label("last action");
            ui.label(self.last_action.map_or("—".into(), |a| format!("{a} {}", crate::sim::Action::from_index(a as i64).map_or("?", |x| x.name()))));
            ui.end_row();
            ui.label("reward / return");
            ui.label(format!("{:.3} / {:.3}", self.last.as_ref().map_or(0.0, |r| r.record.reward), info.episode_return));
            ui.end_row();
            ui.label("d_gg / d_gt");
            ui.label(format!("{:.1} / {:.1}", info.d_gg, info.d_gt));
            ui.end_row();
            if let Some(c) = &info.curriculum {
                ui.label("curriculum");
                ui.label(format!("{c:?}"));
                ui.end_row();
            }
        });
        if let Some(r) = self.last.as_ref().filter(|r| r.record.done()) {
            ui.colored_label(egui::Color32::YELLOW, format!("episode over: {}", crate::sim::Outcome::describe(self.env.episode().outcome, r.info.left_world)));
        }
        if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::LIGHT_RED, e);
        }
        ui.separator();
        ui.label("Agent's observation (newest frame)");
        let channels = self.env.config().frame_channels();
        let h = self.env.obs_shape()[0] / channels;
        let obs = self.env.observation();
        let stack: Vec<egui::ColorImage> = (0..h).filter_map(|j| super::color_image(&crate::observe::frame_image(obs, j, channels), channels)).collect();
        // The newest frame is the stack's last.
        super::show_frame(ui, &mut self.obs_tex, "live-obs", stack.last().cloned(), 252.0);
        ui.label(format!("the stack of {h} frames, oldest first"));
        super::show_stack(ui, &mut self.stack_tex, "live-stack", stack);
        super::plot(ui, "reward", &self.rewards, self.rewards.len().saturating_sub(1), egui::Color32::from_rgb(120, 200, 255));
        super::plot(ui, "return", &self.returns, self.returns.len().saturating_sub(1), egui::Color32::from_rgb(255, 200, 90));
        ui.separator();
        ui.label("Finished episodes");
        egui::ScrollArea::vertical().max_height(140.0).show(ui, |ui| {
            for (i, (o, n, ret)) in self.history.iter().enumerate().rev() {
                ui.monospace(format!("{i:>3} {o:<22} {n:>3} steps {ret:>9.2}"));
            }
        });
        ui.label(egui::RichText::new("arrows/WASD drive · Space pause · N step · R reset · Tab driver · V view · +/- speed").small());
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(Err(e)) = self.finish_recording() {
            eprintln!("error: {e}");
        }
    }
}
