//! [`Env`]: one environment with Gymnasium semantics over a headless Bevy app.

use crate::config::{ConfigError, EnvConfig, Value};
use crate::level::{Layout, Level, LevelError};
use crate::observe::{self, ObsStack, Scene};
use crate::sim::exact::{self, LevelId, SimState, StateError};
use crate::sim::spawn::{self, DrawSpec, EpisodeEntities, SpawnError};
use crate::sim::*;
pub use crate::state::BodyState;
use bevy::prelude::*;
use bevy_rapier2d::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::Path;

/// Why the rapier context's parts are there once an episode is spawned (the `expect`s of
/// `save_state` and `load_state`).
const CONTEXT_PARTS: &str = "spawn_episode makes the context with its simulation and runs the sync that adds the other rapier context parts";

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
    /// A saved state that cannot be loaded here.
    #[error(transparent)]
    State(#[from] StateError),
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
    /// The layout the current episode was spawned from (what a saved state respawns).
    episode_layout: Option<Layout>,
    /// The current episode's entities.
    entities: Option<EpisodeEntities>,
    /// What a saved state must match to be loaded here.
    level_id: std::sync::Arc<LevelId>,
    /// The actions taken in this episode (a saved state's serde form replays them).
    actions: Vec<u8>,
    /// Whether the episode began with a reset (not [`Env::restore`]): what the serde form
    /// of its state can re-create.
    replayable: bool,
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
        let level_id = std::sync::Arc::new(LevelId::of(&level));
        Ok(Env {
            world,
            level,
            rng,
            seeded: false,
            fixed_layout,
            needs_reset: true,
            episode_seed: None,
            clutter_spawned: 0,
            state_reader: None,
            episode_layout: None,
            entities: None,
            level_id,
            actions: Vec::new(),
            replayable: false,
        })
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
        let fixed_layout = Self::fixed_layout_of(&level)?;
        let c = &level.config;
        let world = &mut self.world;
        world.insert_resource(SimConfig { env: c.clone(), curriculum: level.curriculum });
        let pixels = world.resource::<ObsStack>().pixels;
        let mut stack = ObsStack::new(c.agent_history_len as usize, c.frame_channels());
        stack.pixels = pixels;
        world.insert_resource(stack);
        // Spawning is canonical (`spawn::spawn_episode`), so a resource more or less does
        // not change the episodes.
        match &level.curriculum {
            Some(cur) => world.insert_resource(CurriculumState::start(cur)),
            None => drop(world.remove_resource::<CurriculumState>()),
        }
        self.rng = ChaCha8Rng::seed_from_u64(c.seed);
        self.seeded = false;
        self.fixed_layout = fixed_layout;
        self.needs_reset = true;
        self.episode_seed = None;
        self.level_id = std::sync::Arc::new(LevelId::of(&level));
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
            None => spawn::draw_layout(&mut self.rng, DrawSpec { clutter, sides: spawn::clutter_sides(c.randomise_domain), radius })?,
        };
        self.start_episode(layout, params);
        Ok(self.info())
    }

    /// A reset's episode from its layout and domain: the entities spawned in their fixed
    /// order in a clean physics world, the no-op frames, the first observation.
    fn start_episode(&mut self, layout: Layout, params: EpisodeParams) {
        let c = &self.level.config;
        let (mass, noops) = (c.clutter_mass, c.noops);
        let world = &mut self.world;
        self.entities = Some(spawn::spawn_episode(world, &layout, mass, params));
        self.clutter_spawned = layout.clutter.len() as u32;
        self.episode_layout = Some(layout);
        self.actions.clear();
        self.replayable = true;
        world.insert_resource(PendingAction(None));
        world.run_schedule(StepStart);
        world.schedule_scope(PhysicsFrame, |world, frame| {
            for _ in 0..noops {
                frame.run(world);
            }
        });
        world.run_schedule(ResetEnd);
        self.needs_reset = false;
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
        self.actions.push(action.index());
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
    fn kept_snapshot<'a>(world: &World, kept: &'a mut Option<(crate::state::SnapshotReader, crate::state::Snapshot)>) -> Option<&'a crate::state::Snapshot> {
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
        self.entities = Some(spawn::spawn_episode(world, &layout, self.level.config.clutter_mass, params));
        self.clutter_spawned = layout.clutter.len() as u32;
        self.episode_layout = Some(layout);
        self.actions.clear();
        self.replayable = false;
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

    /// Everything that decides this environment's future ([`SimState`]): rapier's whole
    /// pipeline state and the episode's bookkeeping, frame stack, curriculum progress and
    /// random stream. [`Env::load_state`] puts it into any environment of the same level,
    /// which then continues bit for bit as this one would.
    pub fn save_state(&self) -> SimState {
        let rng = if self.seeded { &self.rng } else { &ChaCha8Rng::seed_from_u64(self.level.config.seed) };
        let world = &self.world;
        let episode = self.entities.as_ref().zip(self.episode_layout.as_ref()).map(|(ents, layout)| {
            let ctx = world.entity(ents.context);
            let sim = ctx.get::<RapierContextSimulation>().expect(CONTEXT_PARTS);
            let bodies = ctx.get::<RapierRigidBodySet>().expect(CONTEXT_PARTS);
            let colliders = ctx.get::<RapierContextColliders>().expect(CONTEXT_PARTS);
            let joints = ctx.get::<RapierContextJoints>().expect(CONTEXT_PARTS);
            let outcome = *world.resource::<FrameOutcome>();
            let handles = ents
                .bodies
                .iter()
                .map(|&b| {
                    let b = world.entity(b);
                    let rb =
                        b.get::<RapierRigidBodyHandle>().expect("spawn_episode syncs each body right after spawning it, which makes its rigid-body handle");
                    let co = b.get::<RapierColliderHandle>().expect("spawn_episode syncs each body right after spawning it, which makes its collider handle");
                    (rb.0, co.0)
                })
                .collect();
            exact::EpisodeData {
                layout: layout.clone(),
                params: world.resource::<EpisodeParams>().clone(),
                actions: self.actions.clone(),
                state: world.resource::<EpisodeState>().clone(),
                frame_success: outcome.success,
                frame_left_world: outcome.left_world,
                pending: world.resource::<PendingAction>().0,
                replayable: self.replayable,
                live: Some(Box::new(exact::Physics {
                    islands: sim.islands.clone(),
                    broad_phase: sim.broad_phase.clone(),
                    narrow_phase: sim.narrow_phase.clone(),
                    ccd_solver: sim.ccd_solver.clone(),
                    integration_parameters: sim.integration_parameters,
                    bodies: bodies.bodies.clone(),
                    colliders: colliders.colliders.clone(),
                    impulse_joints: joints.impulse_joints.clone(),
                    multibody_joints: joints.multibody_joints.clone(),
                    handles,
                    obs: self.observation().to_vec(),
                })),
            }
        });
        SimState(std::sync::Arc::new(exact::Inner {
            version: exact::SIM_STATE_VERSION,
            level: self.level_id.clone(),
            rng: exact::RngState::of(rng),
            needs_reset: self.needs_reset,
            episode_seed: self.episode_seed,
            curriculum: world.get_resource::<CurriculumState>().copied(),
            episode,
        }))
    }

    /// Puts a [`SimState`] saved by an environment of the same level into this one: from
    /// here on it continues exactly as the saving environment did from the save. A state of
    /// another level (or other parameters; `seed` aside, the state carries its random
    /// stream) is refused, and nothing changes. The episode's entities are spawned anew
    /// from the state's layout unless this environment's episode has the same one.
    pub fn load_state(&mut self, state: &SimState) -> Result<(), EnvError> {
        let s = &*state.0;
        if !std::sync::Arc::ptr_eq(&s.level, &self.level_id) {
            s.level.check(&self.level_id)?;
        }
        let Some(e) = &s.episode else {
            self.set_bookkeeping(s);
            return Ok(());
        };
        let Some(p) = &e.live else {
            // Read from bytes: the episode again from its start, then a check that it got there.
            self.start_episode(e.layout.clone(), e.params.clone());
            for &a in &e.actions {
                self.step(a as i64).map_err(|_| StateError::Diverged { step: e.state.steps })?;
            }
            if self.episode() != &e.state {
                return Err(StateError::Diverged { step: e.state.steps }.into());
            }
            self.set_bookkeeping(s);
            return Ok(());
        };
        let world = &mut self.world;
        let same = self.entities.is_some() && self.episode_layout.as_ref() == Some(&e.layout);
        if same {
            *world.resource_mut::<EpisodeParams>() = e.params.clone();
        } else {
            // A fresh episode of that layout, as a reset spawns it; its physics is replaced below.
            self.entities = Some(spawn::spawn_episode(world, &e.layout, self.level.config.clutter_mass, e.params.clone()));
            self.clutter_spawned = e.layout.clutter.len() as u32;
            self.episode_layout = Some(e.layout.clone());
            world.insert_resource(PendingAction(None));
            world.run_schedule(StepStart);
        }
        let ents = self.entities.as_ref().expect("either kept (same layout, checked above) or spawned just above");
        let mut ctx = world.entity_mut(ents.context);
        {
            let mut sim = ctx.get_mut::<RapierContextSimulation>().expect(CONTEXT_PARTS);
            sim.islands.clone_from(&p.islands);
            sim.broad_phase.clone_from(&p.broad_phase);
            sim.narrow_phase.clone_from(&p.narrow_phase);
            sim.ccd_solver.clone_from(&p.ccd_solver);
            sim.integration_parameters = p.integration_parameters;
            // Workspace only, but its caches were filled for the physics replaced here.
            sim.pipeline = bevy_rapier2d::rapier::pipeline::PhysicsPipeline::new();
        }
        ctx.get_mut::<RapierRigidBodySet>().expect(CONTEXT_PARTS).bodies.clone_from(&p.bodies);
        ctx.get_mut::<RapierContextColliders>().expect(CONTEXT_PARTS).colliders.clone_from(&p.colliders);
        {
            let mut joints = ctx.get_mut::<RapierContextJoints>().expect(CONTEXT_PARTS);
            joints.impulse_joints.clone_from(&p.impulse_joints);
            joints.multibody_joints.clone_from(&p.multibody_joints);
        }
        // Handles follow the spawn order (gripper, goal, clutter), so they are the state's;
        // should they not be, the bodies' components name the state's handles.
        for (&b, &(rb, co)) in ents.bodies.iter().zip(&p.handles) {
            let mut b = world.entity_mut(b);
            if let Some(mut h) = b.get_mut::<RapierRigidBodyHandle>().filter(|h| h.0 != rb) {
                h.0 = rb;
            }
            if let Some(mut h) = b.get_mut::<RapierColliderHandle>().filter(|h| h.0 != co) {
                h.0 = co;
            }
        }
        world.run_schedule(StateSync);
        world.resource_mut::<EpisodeState>().clone_from(&e.state);
        *world.resource_mut::<FrameOutcome>() = e.frame_outcome();
        world.resource_mut::<PendingAction>().0 = e.pending;
        if !world.resource_mut::<ObsStack>().set_data(&p.obs) {
            // Cannot happen for the same level (the stack's size is its config's).
            return Err(StateError::OtherLevel("its frame stack has another size".into()).into());
        }
        self.actions.clone_from(&e.actions);
        self.replayable = e.replayable;
        self.set_bookkeeping(s);
        Ok(())
    }

    /// A loaded state's bookkeeping outside the episode: the random stream, whether the
    /// episode is over, its seed, the curriculum's progress.
    fn set_bookkeeping(&mut self, s: &exact::Inner) {
        self.rng = s.rng.rng();
        self.seeded = true;
        self.needs_reset = s.needs_reset;
        self.episode_seed = s.episode_seed;
        if let (Some(c), Some(mut now)) = (s.curriculum, self.world.get_resource_mut::<CurriculumState>()) {
            *now = c;
        }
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
