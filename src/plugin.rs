//! [`SimPlugin`]: the whole simulation as one Bevy plugin, what [`crate::env::Env`] runs and
//! what a host app embeds.
//!
//! An agent step runs four schedules, each single-threaded (the order of systems is part of
//! the episode's bits):
//!
//! | schedule | sets, in order | what happens |
//! |---|---|---|
//! | [`StepStart`](crate::sim::StepStart) | [`SimSystems::ApplyAction`] | the pending action becomes the gripper's velocity; rapier's backend sync |
//! | [`PhysicsFrame`](crate::sim::PhysicsFrame) × `agent_act_repeat` | [`SimSystems::Physics`] → [`SimSystems::Outcome`] | ground friction, the rapier step; success / failure after the frame (the caller stops at the first frame that ends the episode) |
//! | [`StepEnd`] | [`SimSystems::Measure`] → [`SimSystems::Reward`] → [`SimSystems::Observe`] → [`SimSystems::Record`] | rapier's writeback, distances and motion, the reward (SPEC §5), the observation frame (SPEC §4), the step's [`StepRecord`] |
//! | [`ResetEnd`] | the same chain | after a reset's spawn and no-op frames: the episode's first observation and its step-0 record |
//!
//! The record written by [`SimSystems::Record`] is what `Env::step` returns and what the
//! recorder, the evaluator, `bge verify` and the Python binding read.

use crate::config::EnvConfig;
use crate::level::Curriculum;
use crate::observe::ObsStack;
use crate::sim::{CurriculumState, EpisodeState, PendingAction, ResetEnd, SimConfig, SimSystems, StepEnd, StepRecord};
use bevy::ecs::schedule::ScheduleLabel;
use bevy::prelude::*;

/// The simulation of one environment: schedules, physics (bevy_rapier2d), reward,
/// observation and the step record, configured for one level's parameters.
pub struct SimPlugin {
    /// The parameters (SPEC §7).
    pub config: EnvConfig,
    /// The level's curriculum, if any (its state then persists across resets).
    pub curriculum: Option<Curriculum>,
}

impl Plugin for SimPlugin {
    fn build(&self, app: &mut App) {
        let c = &self.config;
        app.add_plugins((crate::sim::plugin, crate::reward::plugin, crate::observe::plugin));
        for label in [StepEnd.intern(), ResetEnd.intern()] {
            app.configure_sets(label, SimSystems::Record.after(SimSystems::Observe));
            app.add_systems(label, record_step.in_set(SimSystems::Record));
        }
        // bevy_rapier propagates transforms with bevy_transform's systems; their parallel
        // variant (`multi_threaded`) reads this resource, which TransformPlugin would
        // otherwise insert. Disabled: always propagate, as the serial variant does (in every
        // build, so that the world is the same whatever bevy's features).
        app.insert_resource(bevy::transform::StaticTransformOptimizations::Disabled);
        app.insert_resource(SimConfig { env: c.clone(), curriculum: self.curriculum });
        app.insert_resource(ObsStack::new(c.agent_history_len as usize, c.frame_channels()));
        if let Some(cur) = &self.curriculum {
            app.insert_resource(CurriculumState::start(cur));
        }
    }
}

/// [`SimSystems::Record`]: the step's record, from the episode's state and the action that
/// led to it (none after a reset).
fn record_step(mut state: ResMut<EpisodeState>, action: Res<PendingAction>) {
    let record: StepRecord = state.record(action.0);
    state.last = record;
}
