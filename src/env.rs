//! [`Env`]: one environment with Gymnasium semantics over a headless Bevy app.

use crate::config::{ConfigError, EnvConfig, Value};
use crate::level::{Layout, Level, LevelError};
use crate::observe::{self, ObsStack, Scene};
use crate::sim::spawn::{self, DrawSpec, SpawnError};
use crate::sim::*;
pub use crate::state::BodyState;
use bevy::prelude::*;
use bevy_rapier2d::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;

/// Something the caller asked of an [`Env`] that it cannot do.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// An action outside `0..=3`.
    #[error("invalid action {0}: the actions are 0 (forward), 1 (backward), 2 (turn left), 3 (turn right)")]
    InvalidAction(i64),
    /// `step` before `reset`, or after the episode ended.
    #[error("the episode is over (or was never started): call reset() before step()")]
    NeedsReset,
    /// A bad parameter.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A bad level file.
    #[error(transparent)]
    Level(#[from] LevelError),
    /// A layout could not be drawn.
    #[error(transparent)]
    Spawn(#[from] SpawnError),
    /// A count outside its bounds (see [`crate::limits`]).
    #[error("{what} must lie in 1..={max}, found {found}")]
    Count {
        /// What was counted.
        what: &'static str,
        /// The value given.
        found: u64,
        /// Its bound.
        max: u64,
    },
}

impl EnvError {
    /// `Ok` when `found` lies in `1..=max`, else [`EnvError::Count`].
    pub fn check_count(what: &'static str, found: u64, max: u64) -> Result<(), EnvError> {
        if (1..=max).contains(&found) { Ok(()) } else { Err(EnvError::Count { what, found, max }) }
    }
}

/// What `reset` and `step` report besides the observation (Gymnasium's `info`). Its serde
/// form is the binding's info dict, key for key (`left_world` as text, `curriculum` as a
/// map or null); the default is an environment that has not started.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Info {
    /// Agent steps taken in this episode.
    pub steps: u32,
    /// Physics frames run in this episode (no-ops excluded).
    pub frames: u64,
    /// Gripper centre → goal centre, px.
    pub d_gg: f32,
    /// Goal centre → target centre, px.
    pub d_gt: f32,
    /// `d_gg + d_gt`.
    pub d_total: f32,
    /// The goal reached the target in this step.
    pub is_success: bool,
    /// A body left the world in this step.
    pub failure: bool,
    /// Which body left the world.
    pub left_world: Option<LeftWorld>,
    /// The sum of rewards so far.
    pub episode_return: f32,
    /// The curriculum's state, for a level with a curriculum.
    pub curriculum: Option<CurriculumState>,
    /// Ground friction in force this episode.
    pub friction_coeff: f32,
    /// Clutter items in this episode.
    pub clutter_items: u32,
}

impl Info {
    /// The info of a step: its record's facts under Gymnasium's names (`steps`,
    /// `is_success`, `d_total`) and the episode's context.
    pub fn of(r: &StepRecord, curriculum: Option<CurriculumState>, friction_coeff: f32, clutter_items: u32) -> Info {
        Info {
            steps: r.step,
            frames: r.frames,
            d_gg: r.d_gg,
            d_gt: r.d_gt,
            d_total: r.d_gg + r.d_gt,
            is_success: r.success,
            failure: r.failure,
            left_world: r.left_world,
            episode_return: r.episode_return,
            curriculum,
            friction_coeff,
            clutter_items,
        }
    }
}

/// One step's result: its record (reward, flags, distances; Gymnasium's `reward`,
/// `terminated` and `truncated` are `record`'s fields) and the info Gymnasium reports with
/// it. The observation is lent by [`Env::observation`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepResult {
    /// The step.
    pub record: StepRecord,
    /// The rest.
    pub info: Info,
}

/// How a curriculum level's environment picks its stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurriculumMode {
    /// Start at the first stage and grow with successes (training).
    Progress,
    /// Always the final stage: full radius, all clutter (evaluation).
    Final,
}

/// One environment: a headless Bevy world running the simulation's ECS systems.
///
/// The world is built by a Bevy [`App`] (plugins, schedules, resources), then taken out of
/// it: the env drives its schedules itself, and a bare [`World`] can move between threads
/// (the app's runner cannot), which the vector env and the Python binding need.
pub struct Env {
    world: World,
    level: Level,
    rng: ChaCha8Rng,
    seeded: bool,
    fixed_layout: Option<Layout>,
    needs_reset: bool,
    episode_seed: Option<u64>,
    /// Clutter items in this episode's layout (what [`Info::clutter_items`] reports), kept
    /// when the episode is spawned: counting the entities every step built a `QueryState`
    /// per step, 16 of the step's 26 heap allocations.
    clutter_spawned: u32,
    /// The queries and snapshot [`Env::write_state`] and [`Env::body_states`] read the bodies
    /// through, made once (building a `QueryState` costs more than reading the bodies).
    state_reader: Option<(crate::state::SnapshotReader, crate::state::Snapshot)>,
}


impl Env {
    /// An environment for a level (already validated by [`Level::load`] or
    /// [`Level::with_overrides`]; validated again here).
    pub fn new(level: Level) -> Result<Env, EnvError> {
        level.validate()?;
        let c = &level.config;
        let fixed_layout = Self::fixed_layout_of(&level)?;
        // With bevy's `multi_threaded` feature (on in `window` builds, or in a host app that
        // embeds BGE) some systems (transform propagation) iterate in parallel on the
        // ComputeTaskPool, which a bare World does not set up. If nobody has, an empty pool
        // makes them run serially on the calling thread, as in the headless build; a host
        // app's own pool is used as it is.
        bevy::tasks::ComputeTaskPool::get_or_init(|| bevy::tasks::TaskPoolBuilder::new().num_threads(0).build());
        let mut app = App::new();
        app.add_plugins(crate::plugin::SimPlugin { config: c.clone(), curriculum: level.curriculum });
        app.finish();
        app.cleanup();
        let world = std::mem::take(app.world_mut());
        let rng = ChaCha8Rng::seed_from_u64(c.seed);
        Ok(Env { world, level, rng, seeded: false, fixed_layout, needs_reset: true, episode_seed: None, clutter_spawned: 0, state_reader: None })
    }

    /// The layout every episode of a level starts from: its own, or for a level that is not
    /// randomised, the one its seed draws; `None` for a randomised level.
    fn fixed_layout_of(level: &Level) -> Result<Option<Layout>, EnvError> {
        let c = &level.config;
        Ok(match (&level.layout, c.randomise) {
            (Some(l), _) => Some(l.clone()),
            (None, false) => {
                let mut rng = ChaCha8Rng::seed_from_u64(c.seed);
                let sides = spawn::clutter_sides(false);
                Some(spawn::draw_layout(&mut rng, DrawSpec { clutter: c.clutter_items, sides, radius: None })?)
            }
            (None, true) => None,
        })
    }

    /// Replaces the level in place, as if this were `Env::new(level)` (validated first; on
    /// an error nothing changes): the physics world and its schedules are kept, which is
    /// what makes the editor's live preview cheap (no new app per edit). The next
    /// [`Env::reset`] starts the new level's episode, the same as a fresh environment's.
    pub fn set_level(&mut self, level: Level) -> Result<(), EnvError> {
        level.validate()?;
        if level.curriculum.is_some() != self.level.curriculum.is_some() {
            // Adding or removing the curriculum's resource would give the world's entities
            // other ids than a fresh environment's, and entity ids order some of rapier's
            // work: the episode would differ in the last bits. A new app, then.
            *self = Env::new(level)?;
            return Ok(());
        }
        let fixed_layout = Self::fixed_layout_of(&level)?;
        let c = &level.config;
        let world = &mut self.world;
        world.insert_resource(SimConfig { env: c.clone(), curriculum: level.curriculum });
        let pixels = world.resource::<ObsStack>().pixels;
        let mut stack = ObsStack::new(c.agent_history_len as usize, c.frame_channels());
        stack.pixels = pixels;
        world.insert_resource(stack);
        if let Some(cur) = &level.curriculum {
            world.insert_resource(CurriculumState::start(cur));
        }
        self.rng = ChaCha8Rng::seed_from_u64(c.seed);
        self.seeded = false;
        self.fixed_layout = fixed_layout;
        self.needs_reset = true;
        self.episode_seed = None;
        self.level = level;
        Ok(())
    }

    /// An environment for a level file with `key=value` overrides.
    pub fn from_path(path: impl AsRef<Path>, overrides: &[(String, Value)]) -> Result<Env, EnvError> {
        let level = Level::load(path)?.with_overrides(overrides)?;
        Env::new(level)
    }

    /// The level (its config after overrides).
    pub fn level(&self) -> &Level {
        &self.level
    }

    /// The parameters in force.
    pub fn config(&self) -> &EnvConfig {
        &self.level.config
    }

    /// The ECS world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The ECS world, for front ends that add resources or run schedules of their own.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Sets how a curriculum level picks its stage (no effect on other levels).
    pub fn set_curriculum_mode(&mut self, mode: CurriculumMode) {
        if let Some(cur) = self.level.curriculum {
            let state = match mode {
                CurriculumMode::Progress => CurriculumState::start(&cur),
                CurriculumMode::Final => CurriculumState::final_stage(&cur, self.level.config.clutter_items),
            };
            self.world.insert_resource(state);
        }
    }

    /// The seed the current episode was reset with, if one was given.
    pub fn episode_seed(&self) -> Option<u64> {
        self.episode_seed
    }

    /// Starts an episode. With `Some(seed)` the environment's random stream restarts from
    /// that seed; with `None` it continues (first use: the config's `seed`).
    pub fn reset(&mut self, seed: Option<u64>) -> Result<Info, EnvError> {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
            self.seeded = true;
        } else if !self.seeded {
            self.rng = ChaCha8Rng::seed_from_u64(self.level.config.seed);
            self.seeded = true;
        }
        self.episode_seed = seed;
        let c = self.level.config.clone();
        let (params, mut clutter) = if c.randomise_domain {
            spawn::draw_domain(&mut self.rng, c.clutter_items)
        } else {
            (EpisodeParams { friction_coeff: c.friction_coeff, palette: Palette::default() }, c.clutter_items)
        };
        let mut radius = None;
        if let Some(state) = self.world.get_resource::<CurriculumState>() {
            clutter = state.clutter.min(c.clutter_items);
            radius = Some(state.radius);
        }
        let layout = match &self.fixed_layout {
            Some(l) => l.clone(),
            None => spawn::draw_layout(
                &mut self.rng,
                DrawSpec { clutter, sides: spawn::clutter_sides(c.randomise_domain), radius },
            )?,
        };
        let world = &mut self.world;
        spawn::spawn_episode(world, &layout, c.clutter_mass, params);
        self.clutter_spawned = layout.clutter.len() as u32;
        world.insert_resource(PendingAction(None));
        world.run_schedule(StepStart);
        world.schedule_scope(PhysicsFrame, |world, frame| {
            for _ in 0..c.noops {
                frame.run(world);
            }
        });
        world.run_schedule(ResetEnd);
        self.needs_reset = false;
        Ok(self.info())
    }

    /// Takes one agent step: the action held for `agent_act_repeat` physics frames, stopping
    /// at the first frame that ends the episode.
    pub fn step(&mut self, action: i64) -> Result<StepResult, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset);
        }
        let action = Action::from_index(action).ok_or(EnvError::InvalidAction(action))?;
        let repeat = self.level.config.agent_act_repeat;
        let world = &mut self.world;
        world.insert_resource(PendingAction(Some(action)));
        world.run_schedule(StepStart);
        // The frame schedule is taken out of the world once for the step's frames.
        world.schedule_scope(PhysicsFrame, |world, frame| {
            for _ in 0..repeat {
                frame.run(world);
                if world.resource::<FrameOutcome>().ends_episode() {
                    break;
                }
            }
        });
        world.run_schedule(StepEnd);
        let record = world.resource::<EpisodeState>().last;
        self.needs_reset = record.done();
        Ok(StepResult { record, info: self.info() })
    }

    /// Sets the curriculum's state (for re-simulating a recorded episode).
    pub fn set_curriculum_state(&mut self, state: CurriculumState) {
        if self.level.curriculum.is_some() {
            self.world.insert_resource(state);
        }
    }

    /// The newest frame of the observation stack, interleaved (`84 × 84 × channels`).
    pub fn newest_frame(&self) -> Vec<u8> {
        let c = &self.level.config;
        observe::frame_image(self.observation(), c.agent_history_len as usize - 1, c.frame_channels())
    }

    /// Whether the episode has ended (or never started).
    pub fn needs_reset(&self) -> bool {
        self.needs_reset
    }

    /// The record of the latest step (step 0 after a reset), as [`SimSystems::Record`] wrote it.
    pub fn last_record(&self) -> StepRecord {
        self.episode().last
    }

    /// The current info.
    pub fn info(&self) -> Info {
        let curriculum = self.world.get_resource::<CurriculumState>().copied();
        Info::of(&self.last_record(), curriculum, self.friction_coeff(), self.clutter_spawned)
    }

    /// The episode's state (distances, bests, counters, outcome).
    pub fn episode(&self) -> &EpisodeState {
        self.world.resource::<EpisodeState>()
    }

    /// The stacked observation, `uint8 [history × channels, 84, 84]` C-order.
    pub fn observation(&self) -> &[u8] {
        self.world.resource::<ObsStack>().data()
    }

    /// The observation's shape.
    pub fn obs_shape(&self) -> [usize; 3] {
        self.world.resource::<ObsStack>().shape()
    }

    /// The scene as drawn now (`None` before the first reset).
    pub fn scene(&mut self) -> Option<Scene> {
        observe::scene_of(&mut self.world)
    }

    /// The full 800 × 800 RGB frame, `[800, 800, 3]` (Gymnasium's `rgb_array`).
    pub fn render(&mut self) -> Option<Vec<u8>> {
        self.scene().map(|s| observe::full_frame(&s))
    }

    /// Every body now, read from the physics engine (`None` before the first reset).
    pub fn snapshot(&self) -> Option<crate::state::Snapshot> {
        crate::state::snapshot(&self.world)
    }

    /// Values in the state vector ([`crate::state::state_vector`]).
    pub fn state_len(&self) -> usize {
        crate::state::state_len(&self.level.config)
    }

    /// Writes the state vector into `out` (length [`Env::state_len`]); all zeros before the
    /// first reset.
    pub fn write_state(&mut self, out: &mut [f32]) {
        let config = &self.level.config;
        match Self::kept_snapshot(&self.world, &mut self.state_reader) {
            Some(s) => crate::state::state_vector(config, s, out),
            None => out.fill(0.0),
        }
    }

    /// Every body read into the kept snapshot (`None` before the first reset).
    fn kept_snapshot<'a>(
        world: &World,
        kept: &'a mut Option<(crate::state::SnapshotReader, crate::state::Snapshot)>,
    ) -> Option<&'a crate::state::Snapshot> {
        if kept.is_none() {
            *kept = crate::state::SnapshotReader::new(world).map(|r| (r, Default::default()));
        }
        let (reader, s) = kept.as_mut()?;
        reader.read(world, s).then_some(&*s)
    }

    /// Ground friction in force this episode (domain randomisation draws it per episode).
    pub fn friction_coeff(&self) -> f32 {
        self.world.get_resource::<EpisodeParams>().map(|p| p.friction_coeff).unwrap_or(self.level.config.friction_coeff)
    }

    /// Starts a scratch episode whose bodies are exactly the snapshot's (poses, sizes,
    /// velocities) under `friction_coeff`, with no no-ops: the same physics from that state
    /// on, for a planner that looks ahead ([`crate::policy::expert`]). Contact caches start
    /// empty, so the continuation is close to, not bit for bit, the original's.
    pub fn restore(&mut self, s: &crate::state::Snapshot, friction_coeff: f32) {
        use crate::level::{ClutterItem, Point, Pose};
        let pose = |b: &crate::state::Body| Pose { x: b.pos.x, y: b.pos.y, angle: b.angle };
        let layout = Layout {
            gripper: pose(&s.gripper),
            goal: pose(&s.goal),
            target: Point { x: s.target.x, y: s.target.y },
            clutter: s
                .clutter
                .iter()
                .map(|b| ClutterItem { x: b.pos.x, y: b.pos.y, angle: b.angle, w: 2.0 * b.half.x, h: 2.0 * b.half.y, mass: None })
                .collect(),
        };
        let params = EpisodeParams { friction_coeff, palette: Palette::default() };
        let world = &mut self.world;
        spawn::spawn_episode(world, &layout, self.level.config.clutter_mass, params);
        self.clutter_spawned = layout.clutter.len() as u32;
        let mut q = world.query::<(&mut Velocity, Has<Gripper>, Has<GoalObject>, Option<&Clutter>)>();
        for (mut v, g, o, c) in q.iter_mut(world) {
            let b = if g {
                Some(&s.gripper)
            } else if o {
                Some(&s.goal)
            } else {
                c.and_then(|c| s.clutter.get(c.index))
            };
            if let Some(b) = b {
                *v = Velocity { linear: b.vel, angular: b.spin };
            }
        }
        world.insert_resource(PendingAction(None));
        world.run_schedule(StepStart);
        world.run_schedule(ResetEnd);
        self.needs_reset = false;
    }

    /// Turns the pixel observation on or off. Off, no frame is rendered (the stack keeps
    /// its zeros): state-only use runs at physics speed. Episodes are the same either way.
    pub fn set_pixels(&mut self, on: bool) {
        self.world.resource_mut::<ObsStack>().pixels = on;
    }


    /// Every body's pose and velocity, read from the physics engine, in a fixed order:
    /// gripper, goal, clutter by index.
    pub fn body_states(&mut self) -> Vec<BodyState> {
        let Some(s) = Self::kept_snapshot(&self.world, &mut self.state_reader) else { return Vec::new() };
        let state = |name, b: &crate::state::Body| BodyState { name, pose: [b.pos.x, b.pos.y, b.angle], velocity: [b.vel.x, b.vel.y, b.spin] };
        let mut out = Vec::with_capacity(2 + s.clutter.len());
        out.push(state(BodyId::Gripper, &s.gripper));
        out.push(state(BodyId::Goal, &s.goal));
        // Clutter indices are the layout's positions (`spawn_episode`), as the snapshot orders them.
        out.extend(s.clutter.iter().enumerate().map(|(i, b)| state(BodyId::Clutter(i), b)));
        out.sort_by_key(|b| b.name);
        out
    }
}
