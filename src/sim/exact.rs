//! [`SimState`]: everything that decides an environment's future, as one value (SPEC §11).
//!
//! A state holds rapier's whole pipeline state (the body, collider and joint sets with their
//! handles' order, the island manager with sleeping, the broad phase, the narrow phase with
//! its contact manifolds and their warm-start impulses, the CCD solver, the integration
//! parameters) and BGE's bookkeeping (the episode's counters, distances and bests, the
//! outcome so far, the last record, the pending action, the frame stack, the episode's
//! domain parameters and layout, the curriculum's progress and the random stream that draws
//! the next layouts and domains). [`crate::env::Env::load_state`] puts it into any
//! environment of the same level, which then continues bit for bit as the one that saved it.
//!
//! Its serde form ([`SimState::to_bytes`]) is versioned ([`SIM_STATE_VERSION`]) and holds
//! how the state was reached, which loading re-simulates.

use super::{Action, CurriculumState, EpisodeParams, EpisodeState, FrameOutcome, LeftWorld};
use crate::level::{Curriculum, Layout, Level};
use bevy_rapier2d::rapier::prelude::{
    CCDSolver, ColliderHandle, ColliderSet, DefaultBroadPhase, ImpulseJointSet, IntegrationParameters, IslandManager, MultibodyJointSet, NarrowPhase,
    RigidBodyHandle, RigidBodySet,
};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The version of [`SimState`]'s serde form; a state of another version is refused.
pub const SIM_STATE_VERSION: u32 = 1;

/// A state could not be loaded (or read): what is wrong, in words.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    /// Saved in an environment of another level (or with other parameters).
    #[error("the state belongs to another level: {0}")]
    OtherLevel(String),
    /// A serde form of another version.
    #[error("the state's format is version {found}; this build reads version {SIM_STATE_VERSION}")]
    Version {
        /// The version found.
        found: u32,
    },
    /// Bytes that are not a state.
    #[error("not a saved state: {0}")]
    Corrupt(String),
    /// The state of an episode begun by `Env::restore`, which its serde form cannot re-create.
    #[error("the state of an episode begun by restore() (not a reset) has no serde form; save it after a reset")]
    NotReplayable,
    /// Re-simulating a state read from bytes did not arrive at the state it records (another
    /// build's physics, or an edited file).
    #[error("re-simulating the saved episode to step {step} did not arrive at the state saved (another build of the physics, or an edited file)")]
    Diverged {
        /// The step re-simulated to.
        step: u32,
    },
}

/// What a state must match to be loaded: the level's name, its parameters (all but `seed`,
/// which only starts the random stream the state carries), its layout and its curriculum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelId {
    name: String,
    config: Vec<(String, String)>,
    layout: Option<Layout>,
    curriculum: Option<Curriculum>,
}

impl LevelId {
    /// The identity of a level.
    pub fn of(level: &Level) -> LevelId {
        LevelId {
            name: level.name.clone(),
            config: level.config.pairs().into_iter().filter(|(k, _)| *k != "seed").map(|(k, v)| (k.to_owned(), v)).collect(),
            layout: level.layout.clone(),
            curriculum: level.curriculum,
        }
    }

    /// `Ok` when the same; else what differs, in words.
    pub fn check(&self, env: &LevelId) -> Result<(), StateError> {
        if self == env {
            return Ok(());
        }
        let problem = if self.name != env.name {
            format!("it was saved in level `{}`, this environment runs `{}`", self.name, env.name)
        } else if let Some(((k, a), (_, b))) = self.config.iter().zip(&env.config).find(|(a, b)| a != b) {
            format!("level `{}` was saved with {k}={a}, this environment has {k}={b}", self.name)
        } else if self.layout != env.layout {
            format!("level `{}` was saved with another fixed layout", self.name)
        } else if self.curriculum != env.curriculum {
            format!("level `{}` was saved with another curriculum", self.name)
        } else {
            format!("level `{}` was saved with other parameters", self.name)
        };
        Err(StateError::OtherLevel(problem))
    }
}

/// rapier's pipeline state: every set and structure its step reads or writes from one step
/// to the next. The pipeline itself (`PhysicsPipeline`) is workspace: a load gives the
/// environment a fresh one.
#[derive(Clone)]
pub(crate) struct Physics {
    pub islands: IslandManager,
    pub broad_phase: DefaultBroadPhase,
    pub narrow_phase: NarrowPhase,
    pub ccd_solver: CCDSolver,
    pub integration_parameters: IntegrationParameters,
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    pub impulse_joints: ImpulseJointSet,
    pub multibody_joints: MultibodyJointSet,
    /// Each body's rapier handles, in [`super::BodyId`] order (gripper, goal, clutter).
    pub handles: Vec<(RigidBodyHandle, ColliderHandle)>,
    /// The frame stack (oldest frame first).
    pub obs: Vec<u8>,
}

/// The running episode: how it began (its layout and domain, as a reset spawned them) and
/// the actions since, its bookkeeping, and (in a state saved in this process) its physics.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct EpisodeData {
    pub layout: Layout,
    pub params: EpisodeParams,
    pub actions: Vec<u8>,
    pub state: EpisodeState,
    #[serde(skip)]
    pub frame_success: bool,
    #[serde(skip)]
    pub frame_left_world: Option<LeftWorld>,
    #[serde(skip)]
    pub pending: Option<Action>,
    /// Whether the episode began with a reset (one begun by `Env::restore` has no serde form).
    #[serde(skip)]
    pub replayable: bool,
    /// The copied physics and frame stack: `None` in a state read from bytes, whose load
    /// re-simulates the episode from its start.
    #[serde(skip)]
    pub live: Option<Box<Physics>>,
}

impl EpisodeData {
    pub fn frame_outcome(&self) -> FrameOutcome {
        FrameOutcome { success: self.frame_success, left_world: self.frame_left_world }
    }
}

/// The random stream of an environment (layouts and domains), exactly: its seed, stream
/// and word position.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: u128,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState { seed: rng.get_seed(), stream: rng.get_stream(), word_pos: rng.get_word_pos() }
    }

    pub fn rng(&self) -> ChaCha8Rng {
        use rand::SeedableRng;
        let mut r = ChaCha8Rng::from_seed(self.seed);
        r.set_stream(self.stream);
        r.set_word_pos(self.word_pos);
        r
    }
}

/// The inside of a [`SimState`]; its serde form is the file format.
#[derive(Clone, Serialize, Deserialize)]
pub(crate) struct Inner {
    pub version: u32,
    #[serde(with = "arc_level")]
    pub level: Arc<LevelId>,
    pub rng: RngState,
    pub needs_reset: bool,
    pub episode_seed: Option<u64>,
    pub curriculum: Option<CurriculumState>,
    pub episode: Option<EpisodeData>,
}

/// Everything that decides an environment's future ([`crate::env::Env::save_state`]); a
/// clone shares the saved data (a reference count), so copying a state costs nothing.
#[derive(Clone)]
pub struct SimState(pub(crate) Arc<Inner>);

impl std::fmt::Debug for SimState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let i = &*self.0;
        f.debug_struct("SimState")
            .field("level", &i.level.name)
            .field("step", &i.episode.as_ref().map(|e| e.state.steps))
            .field("needs_reset", &i.needs_reset)
            .finish_non_exhaustive()
    }
}

#[derive(Deserialize)]
struct VersionOnly {
    version: u32,
}

impl SimState {
    /// The level's name the state was saved in.
    pub fn level_name(&self) -> &str {
        &self.0.level.name
    }

    /// The agent step the state was saved at (`None` before the first reset).
    pub fn step(&self) -> Option<u32> {
        self.0.episode.as_ref().map(|e| e.state.steps)
    }

    /// The versioned serde form (JSON, floats exact): what a file or a pickle holds. It
    /// keeps how the state was reached — the level's identity, the episode's layout and
    /// domain as its reset drew them, the actions since, the random stream, the curriculum's
    /// progress — and the episode's bookkeeping as a check; reading it back
    /// ([`SimState::from_bytes`], then [`crate::env::Env::load_state`]) re-simulates the
    /// episode, which is exact because an episode depends only on its level, layout, domain
    /// and actions. An episode begun by `Env::restore` (not a reset) has no such form.
    pub fn to_bytes(&self) -> Result<Vec<u8>, StateError> {
        if self.0.episode.as_ref().is_some_and(|e| !e.replayable) {
            return Err(StateError::NotReplayable);
        }
        serde_json::to_vec(&*self.0).map_err(|e| StateError::Corrupt(e.to_string()))
    }

    /// A state from [`SimState::to_bytes`]'s form.
    pub fn from_bytes(bytes: &[u8]) -> Result<SimState, StateError> {
        // The version first, alone, so that another version is named rather than misread.
        let v: VersionOnly = serde_json::from_slice(bytes).map_err(|e| StateError::Corrupt(e.to_string()))?;
        if v.version != SIM_STATE_VERSION {
            return Err(StateError::Version { found: v.version });
        }
        let mut inner: Inner = serde_json::from_slice(bytes).map_err(|e| StateError::Corrupt(e.to_string()))?;
        if let Some(e) = &mut inner.episode {
            e.replayable = true;
            if e.actions.len() != e.state.steps as usize {
                return Err(StateError::Corrupt(format!("{} actions for step {}", e.actions.len(), e.state.steps)));
            }
        }
        Ok(SimState(Arc::new(inner)))
    }
}

mod arc_level {
    use super::LevelId;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::sync::Arc;

    pub fn serialize<S: Serializer>(v: &Arc<LevelId>, s: S) -> Result<S::Ok, S::Error> {
        v.as_ref().serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Arc<LevelId>, D::Error> {
        LevelId::deserialize(d).map(Arc::new)
    }
}
