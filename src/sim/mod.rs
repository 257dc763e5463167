//! The simulated table as ECS: components, the schedules an agent step runs, and the
//! systems in them (SPEC §1–3, §6).
//!
//! One agent step runs three schedules on a single-threaded executor:
//! - [`StepStart`]: [`control::apply_action`], then bevy_rapier's ECS→rapier sync.
//! - [`PhysicsFrame`], `agent_act_repeat` times: [`friction::ground_friction`], the rapier
//!   step, [`outcome::check_outcome`]. The step stops at the first frame that ends the episode.
//! - [`StepEnd`]: rapier→ECS writeback, [`outcome::measure`], the reward, the observation.
//!
//! A reset runs [`StepStart`], `noops` frames of [`PhysicsFrame`], then [`ResetEnd`].

pub mod control;
pub mod exact;
pub mod friction;
pub mod outcome;
pub mod spawn;

use crate::config::EnvConfig;
use crate::level::{Curriculum, Layout};
use bevy::ecs::schedule::{ScheduleLabel, SingleThreadedExecutor};
use bevy::prelude::*;
use bevy_rapier2d::prelude::*;
use serde::{Deserialize, Serialize};

pub use crate::body::{BodyId, GOAL_HALF, GRIPPER_RADIUS, TARGET_RADIUS};
/// Gravity of the ground friction model, px/s² (100 px = 1 m).
pub const G: f32 = 981.0;
pub use crate::DT;
/// Gap kept between spawned bounding circles, px.
pub const SPAWN_GAP: f32 = 5.0;
/// Spawn centres are drawn in `[SPAWN_MIN, SPAWN_MAX]²`.
pub const SPAWN_MIN: f32 = 80.0;
/// See [`SPAWN_MIN`].
pub const SPAWN_MAX: f32 = 720.0;
/// Friction between bodies.
pub const CONTACT_FRICTION: f32 = 0.5;

/// The gripper's three parts in its own frame: (centre x, centre y, half width, half height).
pub const GRIPPER_PARTS: [(f32, f32, f32, f32); 3] = [
    (-25.0, 0.0, 5.0, 40.0), // palm: x ∈ [−30, −20], y ∈ [−40, 40]
    (0.0, -35.0, 20.0, 5.0), // finger: x ∈ [−20, 20], y ∈ [−40, −30]
    (0.0, 35.0, 20.0, 5.0),  // finger: x ∈ [−20, 20], y ∈ [30, 40]
];

/// The gripper's parts placed in the world for a gripper at `pose` (mouth centre, heading):
/// each part's centre and angle, and its half extents.
pub fn gripper_parts_at(pose: [f32; 3]) -> [([f32; 3], [f32; 2]); 3] {
    let [x, y, a] = pose;
    let (sin, cos) = a.sin_cos();
    GRIPPER_PARTS.map(|(px, py, hx, hy)| ([x + cos * px - sin * py, y + sin * px + cos * py, a], [hx, hy]))
}

/// Runs first in an agent step: the action, then the ECS→rapier sync.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct StepStart;
/// One physics frame; run `agent_act_repeat` times per agent step.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct PhysicsFrame;
/// Runs last in an agent step: writeback, measurements, reward, observation.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct StepEnd;
/// Runs last in a reset: writeback, measurements, the episode's first observation.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct ResetEnd;
/// Runs when a [`exact::SimState`] is loaded, after its physics is put in: rapier's
/// writeback alone, so the bodies' components (and bevy_rapier's record of the transforms it
/// wrote) are the ones the saving environment's last writeback left.
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct StateSync;

/// The system sets of an agent step, chained in this order by [`plugin`].
#[derive(SystemSet, Clone, Debug, PartialEq, Eq, Hash)]
pub enum SimSystems {
    /// Turn the pending action into the gripper's velocity.
    ApplyAction,
    /// Ground friction, the rapier step.
    Physics,
    /// Success / failure after the frame.
    Outcome,
    /// Distances and motion after the step.
    Measure,
    /// The reward of the step.
    Reward,
    /// Rendering the observation frame.
    Observe,
    /// Writing the step's [`StepRecord`] (into [`EpisodeState::last`]).
    Record,
}

/// The gripper: a kinematic U-shaped body.
#[derive(Component, Debug, Default)]
pub struct Gripper;
/// The object to push onto the target.
#[derive(Component, Debug, Default)]
pub struct GoalObject;
/// The target disc: nothing collides with it.
#[derive(Component, Debug)]
pub struct Target {
    /// Radius, px.
    pub radius: f32,
}
/// A clutter rectangle.
#[derive(Component, Debug)]
pub struct Clutter {
    /// Index in the layout.
    pub index: usize,
}
/// A rectangle's half extents (goal and clutter), for rendering and friction.
#[derive(Component, Debug, Clone, Copy)]
pub struct HalfExtents(pub Vec2);
/// A body that ground friction slows: its radius of gyration, px.
#[derive(Component, Debug, Clone, Copy)]
pub struct GroundFriction {
    /// `sqrt(I / m)` about the centre.
    pub radius_of_gyration: f32,
}
/// Marks every entity an episode spawns, so a reset can despawn them all.
#[derive(Component, Debug, Default)]
pub struct EpisodeEntity;

/// The config the environment runs with (the level's, after overrides).
#[derive(Resource, Debug, Clone)]
pub struct SimConfig {
    /// The parameters of SPEC §7.
    pub env: EnvConfig,
    /// The level's curriculum, if any.
    pub curriculum: Option<Curriculum>,
}

/// What varies per episode under domain randomisation (SPEC §6).
#[derive(Resource, Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeParams {
    /// Ground friction coefficient in force this episode.
    pub friction_coeff: f32,
    /// Colours in force this episode.
    pub palette: Palette,
}

/// The colours of SPEC §4, RGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Palette {
    /// Table.
    pub background: [u8; 3],
    /// Target disc.
    pub target: [u8; 3],
    /// Goal object.
    pub goal: [u8; 3],
    /// Clutter.
    pub clutter: [u8; 3],
    /// Gripper.
    pub gripper: [u8; 3],
    /// Border line.
    pub border: [u8; 3],
    /// Outside the world (agent-centric view).
    pub out_of_world: [u8; 3],
}

impl Palette {
    /// Every colour passed through `f`.
    pub fn map(&self, f: impl Fn([u8; 3]) -> [u8; 3]) -> Palette {
        Palette {
            background: f(self.background),
            target: f(self.target),
            goal: f(self.goal),
            clutter: f(self.clutter),
            gripper: f(self.gripper),
            border: f(self.border),
            out_of_world: f(self.out_of_world),
        }
    }
}

impl Default for Palette {
    fn default() -> Self {
        Palette {
            background: [255, 255, 255],
            target: [255, 255, 0],
            goal: [0, 200, 0],
            clutter: [0, 0, 255],
            gripper: [255, 0, 0],
            border: [0, 0, 0],
            out_of_world: [0, 0, 0],
        }
    }
}

/// The action held during the current agent step.
#[derive(Resource, Debug, Default, Clone, Copy)]
pub struct PendingAction(pub Option<Action>);

/// An agent action (SPEC §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Action {
    /// 0: along the heading.
    Forward,
    /// 1: against the heading.
    Backward,
    /// 2: counter-clockwise on screen.
    TurnLeft,
    /// 3: clockwise on screen.
    TurnRight,
}

impl Action {
    /// All four, by index.
    pub const ALL: [Action; 4] = [Action::Forward, Action::Backward, Action::TurnLeft, Action::TurnRight];

    /// The action with this index, or `None` outside 0..=3.
    pub fn from_index(i: i64) -> Option<Action> {
        usize::try_from(i).ok().and_then(|i| Self::ALL.get(i).copied())
    }
    /// The action's index.
    pub fn index(self) -> u8 {
        self as u8
    }

    /// What the action does, as the window tools label it.
    pub fn name(self) -> &'static str {
        match self {
            Action::Forward => "forward",
            Action::Backward => "backward",
            Action::TurnLeft => "turn left",
            Action::TurnRight => "turn right",
        }
    }
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The goal's centre is on the target.
    Success,
    /// A body's centre left the world.
    Failure,
    /// `max_timesteps` steps passed.
    Truncated,
}

impl Outcome {
    /// Its name as serialised: `success`, `failure` or `truncated`.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Success => "success",
            Outcome::Failure => "failure",
            Outcome::Truncated => "truncated",
        }
    }

    /// How an episode ended, as the tools show it: `success`, `failure: goal left`,
    /// `truncated`, or `cut off` for an episode that did not end (a recording stopped).
    pub fn describe(outcome: Option<Outcome>, left_world: Option<LeftWorld>) -> String {
        match (outcome, left_world) {
            (Some(Outcome::Failure), Some(body)) => format!("failure: {body} left"),
            (Some(o), _) => o.name().to_owned(),
            (None, _) => "cut off".to_owned(),
        }
    }
}

impl BodyId {
    /// The identity of a dynamic or kinematic body from its marker components (`None` for
    /// an entity that is none of them).
    pub fn of(gripper: bool, goal: bool, clutter: Option<&Clutter>) -> Option<BodyId> {
        if gripper {
            Some(BodyId::Gripper)
        } else if goal {
            Some(BodyId::Goal)
        } else {
            clutter.map(|c| BodyId::Clutter(c.index))
        }
    }
}

/// Which body's centre left the world (never the target).
pub type LeftWorld = BodyId;

/// `left_world` in a message: the body's name as text (`gripper`, `goal`, `clutter N`),
/// one JSON type whatever the body; the first format's `{"clutter": N}` still reads.
pub(crate) mod left_world_text {
    use crate::sim::LeftWorld;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<LeftWorld>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(w) => s.collect_str(w),
            None => s.serialize_none(),
        }
    }

    /// The first format's clutter item, `{"clutter": N}` (its other bodies were plain text).
    #[derive(Deserialize)]
    #[serde(rename_all = "snake_case")]
    enum Old {
        Clutter(usize),
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Either {
        Text(String),
        Old(Old),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<LeftWorld>, D::Error> {
        use serde::de::Error;
        Ok(match Option::<Either>::deserialize(d)? {
            None => None,
            Some(Either::Old(Old::Clutter(i))) => Some(LeftWorld::Clutter(i)),
            Some(Either::Text(t)) => Some(t.parse().map_err(|e| D::Error::custom(format!("left_world {e}")))?),
        })
    }
}

/// The outcome check's verdict after the latest physics frame.
#[derive(Resource, Debug, Default, Clone, Copy, PartialEq)]
pub struct FrameOutcome {
    /// The goal's centre is within the target's radius.
    pub success: bool,
    /// The first body found outside the world, if any.
    pub left_world: Option<LeftWorld>,
}

impl FrameOutcome {
    /// Whether this frame ends the episode.
    pub fn ends_episode(&self) -> bool {
        self.success || self.left_world.is_some()
    }
}

/// The state of the running episode (SPEC §5's distances, counters and the outcome).
#[derive(Resource, Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeState {
    /// Agent steps taken.
    pub steps: u32,
    /// Physics frames run since the reset (no-ops excluded).
    pub frames: u64,
    /// Gripper centre → goal centre, px.
    pub d_gg: f32,
    /// Goal centre → target centre, px.
    pub d_gt: f32,
    /// Distances at the previous step.
    pub prev_d_gg: f32,
    /// See [`EpisodeState::prev_d_gg`].
    pub prev_d_gt: f32,
    /// `d_gg + d_gt` after the no-ops.
    pub init_total: f32,
    /// Smallest `d_total` so far.
    pub best_total: f32,
    /// Smallest `d_gg` so far.
    pub best_gg: f32,
    /// Smallest `d_gt` so far.
    pub best_gt: f32,
    /// Consecutive steps in which neither gripper nor goal moved.
    pub notmoving: u32,
    /// Reward of the latest step.
    pub reward: f32,
    /// Sum of rewards so far.
    pub episode_return: f32,
    /// Set once the episode is over.
    pub outcome: Option<Outcome>,
    /// Which body left, for a failure.
    pub left_world: Option<LeftWorld>,
    /// Gripper and goal poses at the previous step (x, y, angle), for `notmoving`.
    pub prev_gripper: [f32; 3],
    /// See [`EpisodeState::prev_gripper`].
    pub prev_goal: [f32; 3],
    /// The record of the latest step (or of the reset), written by [`SimSystems::Record`]
    /// at the end of each step.
    #[serde(default)]
    pub last: StepRecord,
}

/// The record of one agent step (step 0: the state after a reset), declared once: what
/// [`crate::env::Env::step`] returns, what a recording's `bge.Step` message carries (with its
/// episode index), and what `Info`, the eval's episode results and the Python info dicts are
/// read from. It is a view of [`EpisodeState`], which the step's systems write, plus the
/// action, written by [`SimSystems::Record`] into [`EpisodeState::last`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step number (0 = after the reset).
    pub step: u32,
    /// The action taken to reach this step (None for step 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action: Option<u8>,
    /// The step's reward.
    pub reward: f32,
    /// Return so far.
    pub episode_return: f32,
    /// Success or failure.
    pub terminated: bool,
    /// `max_timesteps` reached.
    pub truncated: bool,
    /// The goal reached the target.
    pub success: bool,
    /// A body left the world.
    pub failure: bool,
    /// Which body.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "left_world_text")]
    pub left_world: Option<LeftWorld>,
    /// Gripper centre → goal centre, px.
    pub d_gg: f32,
    /// Goal centre → target centre, px.
    pub d_gt: f32,
    /// Physics frames since the reset (no-ops excluded).
    pub frames: u64,
}

impl StepRecord {
    /// The episode's outcome at this step (None while it runs).
    pub fn outcome(&self) -> Option<Outcome> {
        if self.success {
            Some(Outcome::Success)
        } else if self.failure {
            Some(Outcome::Failure)
        } else if self.truncated {
            Some(Outcome::Truncated)
        } else {
            None
        }
    }

    /// Whether the episode ended at this step.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }

    /// Equal field by field, the floats bit for bit (what `bge verify` asks of a
    /// re-simulated step).
    pub fn same_bits(&self, o: &StepRecord) -> bool {
        let floats = |r: &StepRecord| [r.reward, r.episode_return, r.d_gg, r.d_gt].map(f32::to_bits);
        floats(self) == floats(o)
            && (self.step, self.action, self.terminated, self.truncated, self.success, self.failure, self.left_world, self.frames)
                == (o.step, o.action, o.terminated, o.truncated, o.success, o.failure, o.left_world, o.frames)
    }
}

impl EpisodeState {
    /// The record of the step that led here, taken with `action` (None: the reset).
    pub fn record(&self, action: Option<Action>) -> StepRecord {
        let (success, failure) = (self.outcome == Some(Outcome::Success), self.outcome == Some(Outcome::Failure));
        StepRecord {
            step: self.steps,
            action: action.map(|a| a.index()),
            reward: self.reward,
            episode_return: self.episode_return,
            terminated: success || failure,
            truncated: self.outcome == Some(Outcome::Truncated),
            success,
            failure,
            left_world: self.left_world,
            d_gg: self.d_gg,
            d_gt: self.d_gt,
            frames: self.frames,
        }
    }
}

/// The curriculum's progress (SPEC §6); persists across resets of one environment.
#[derive(Resource, Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurriculumState {
    /// Current spawn radius, px.
    pub radius: f32,
    /// Current clutter count.
    pub clutter: u32,
    /// Successful episodes so far.
    pub successes: u32,
}

/// The largest radius: the world's diagonal (no constraint).
pub const FULL_RADIUS: f32 = crate::WORLD_SIZE * std::f32::consts::SQRT_2;

impl CurriculumState {
    /// The first stage of a curriculum.
    pub fn start(c: &Curriculum) -> Self {
        CurriculumState { radius: c.start_radius.min(FULL_RADIUS), clutter: c.start_clutter, successes: 0 }
    }
    /// The final stage: full radius and all clutter.
    pub fn final_stage(c: &Curriculum, clutter_items: u32) -> Self {
        let _ = c;
        CurriculumState { radius: FULL_RADIUS, clutter: clutter_items, successes: u32::MAX }
    }
    /// Records a success: the radius grows by `growth`, the clutter every `clutter_every`.
    pub fn on_success(&mut self, c: &Curriculum, clutter_items: u32) {
        self.successes = self.successes.saturating_add(1);
        self.radius = (self.radius + c.growth).min(FULL_RADIUS);
        let extra = self.successes / c.clutter_every.max(1);
        self.clutter = (c.start_clutter.saturating_add(extra)).min(clutter_items);
    }
}

/// bevy_rapier's backend sync (`RapierPhysicsPlugin::get_systems(PhysicsSet::SyncBackend)`,
/// in its order) without the systems that have nothing to do in BGE's worlds, which ran
/// once per step each: the configuration's set-up (`spawn_episode` inserts it), character
/// controllers, joints, initial impulses, and everything about entity hierarchies (no BGE
/// body has a parent). Its writeback likewise keeps `writeback_rigid_bodies` alone: nothing
/// reads `CollidingEntities` or `ReadMassProperties`.
fn sync_backend() -> bevy::ecs::schedule::ScheduleConfigs<bevy::ecs::system::ScheduleSystem> {
    use bevy_rapier2d::plugin::systems as rs;
    (
        bevy::transform::systems::sync_simple_transforms,
        rs::on_change_context,
        rs::sync_removals,
        rs::init_rigid_bodies,
        rs::init_colliders,
        rs::apply_scale,
        rs::apply_collider_user_changes,
        rs::apply_rigid_body_user_changes,
    )
        .chain()
        .in_set(PhysicsSet::SyncBackend)
}

/// Registers the simulation's schedules, resources and systems on an app.
pub fn plugin(app: &mut App) {
    for label in [StepStart.intern(), PhysicsFrame.intern(), StepEnd.intern(), ResetEnd.intern(), StateSync.intern()] {
        let mut schedule = Schedule::new(label);
        schedule.set_executor(SingleThreadedExecutor::new());
        app.add_schedule(schedule);
    }
    app.add_plugins(
        RapierPhysicsPlugin::<NoUserData>::default()
            .with_default_system_setup(false)
            .with_custom_initialization(RapierContextInitialization::NoAutomaticRapierContext),
    );
    app.insert_resource(TimestepMode::Fixed { dt: DT, substeps: 1 })
        .init_resource::<Time>()
        .init_resource::<PendingAction>()
        .init_resource::<FrameOutcome>()
        .init_resource::<EpisodeState>();

    for label in [StepEnd.intern(), ResetEnd.intern()] {
        app.configure_sets(label, (SimSystems::Measure, SimSystems::Reward, SimSystems::Observe).chain());
    }
    app.configure_sets(PhysicsFrame, (SimSystems::Physics, SimSystems::Outcome).chain());

    app.add_systems(StepStart, (control::apply_action.in_set(SimSystems::ApplyAction), sync_backend()).chain());
    app.add_systems(
        PhysicsFrame,
        (
            (friction::ground_friction, RapierPhysicsPlugin::<NoUserData>::get_systems(PhysicsSet::StepSimulation)).chain().in_set(SimSystems::Physics),
            outcome::check_outcome.in_set(SimSystems::Outcome),
        ),
    );
    for label in [StepEnd.intern(), ResetEnd.intern()] {
        app.add_systems(label, bevy_rapier2d::plugin::systems::writeback_rigid_bodies.in_set(PhysicsSet::Writeback).before(SimSystems::Measure));
    }
    app.add_systems(StateSync, bevy_rapier2d::plugin::systems::writeback_rigid_bodies);
    app.add_systems(StepEnd, outcome::measure.in_set(SimSystems::Measure));
    app.add_systems(ResetEnd, outcome::measure_initial.in_set(SimSystems::Measure));
}
