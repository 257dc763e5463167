//! [`EpisodeRecorder`]: turns an [`Env`]'s episodes into [`RecordedEpisode`]s, step by step,
//! from each step's [`StepRecord`] and the bodies read from the physics engine. Anything
//! that drives an `Env` (`bge eval`, `bge play`, the editor's test run) records the same
//! way: call [`EpisodeRecorder::after_reset`] and [`EpisodeRecorder::after_step`].

use super::{BodyInfo, EpisodeMsg, RecordedEpisode, RecordedStep, StateMsg, StepMsg};
use crate::env::Env;
use crate::sim::{BodyId, Clutter, CurriculumState, EpisodeParams, GoalObject, Gripper, HalfExtents, StepRecord, Target};
use bevy::prelude::*;

/// A fingerprint of the observation raster this build draws with: the first 16 hex digits
/// of the sha256 of the frames of a short fixed run (the default config after a seeded
/// reset and 8 steps, gray and RGB), computed once per process. Stamped on every recorded
/// header: a recording's frames can be compared bit for bit with a re-simulation's only
/// when both were drawn by the same raster (its pixels changed on 2026-12-22, and may
/// again), so `bge verify` compares them when the stamps agree and says when they do not.
pub fn raster_fingerprint() -> &'static str {
    static FINGERPRINT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    FINGERPRINT.get_or_init(|| {
        let mut frames = Vec::new();
        for grayscale in [true, false] {
            let config = crate::config::EnvConfig { grayscale, ..Default::default() };
            let Ok(mut env) = Env::new(crate::level::Level::from_config("raster", config)) else { continue };
            if env.reset(Some(7)).is_err() {
                continue;
            }
            frames.extend_from_slice(env.observation());
            for a in [0, 1, 2, 3, 0, 0, 2, 1] {
                if env.needs_reset() || env.step(a).is_err() {
                    break;
                }
                frames.extend_from_slice(env.observation());
            }
        }
        crate::util::sha256_hex(&frames)[..16].to_owned()
    })
}

/// Buffers one environment's running episode for an MCAP [`super::Recorder`].
pub struct EpisodeRecorder {
    policy: String,
    policy_sha256: Option<String>,
    level_ron: String,
    attachment: String,
    current: Option<RecordedEpisode>,
    finished: Option<RecordedEpisode>,
}

impl EpisodeRecorder {
    /// A recorder for `env`'s episodes; `policy` names what drives them (`random`, a model
    /// path, `expert`, `keyboard`), with the model's sha256.
    pub fn new(env: &Env, policy: &str, policy_sha256: Option<String>) -> EpisodeRecorder {
        let level_ron = env.level().to_ron();
        let attachment = super::level_attachment_name(&env.level().name, &level_ron);
        EpisodeRecorder { policy: policy.to_owned(), policy_sha256, level_ron, attachment, current: None, finished: None }
    }

    /// Names what drives the episodes from the next reset on.
    pub fn set_policy(&mut self, policy: &str, policy_sha256: Option<String>) {
        self.policy = policy.to_owned();
        self.policy_sha256 = policy_sha256;
    }

    /// Starts a new episode from `env`'s state after its reset (with `seed`). An episode
    /// still running is kept, cut off, as the finished one.
    pub fn after_reset(&mut self, env: &mut Env, seed: Option<u64>) {
        let (header, bodies) = header_at_reset(env, seed, &self.policy, self.policy_sha256.clone(), &self.attachment);
        if let Some(cut) = self.current.take() {
            self.finished = Some(cut);
        }
        let record = env.last_record();
        let step = RecordedStep { step: StepMsg { episode: 0, record }, state: StateMsg { episode: 0, step: 0, bodies }, frame: env.newest_frame() };
        self.current = Some(RecordedEpisode { header, steps: vec![step], level_ron: self.level_ron.clone() });
    }

    /// Adds the step `env` just took (its `record`, as [`Env::step`] returned it). The
    /// episode is finished when the record ends it.
    pub fn after_step(&mut self, env: &mut Env, record: &StepRecord) {
        let Some(cur) = self.current.as_mut() else { return };
        let bodies = env.body_states();
        cur.steps.push(RecordedStep {
            step: StepMsg { episode: 0, record: *record },
            state: StateMsg { episode: 0, step: record.step, bodies },
            frame: env.newest_frame(),
        });
        cur.header.steps = record.step;
        cur.header.episode_return = record.episode_return;
        if record.done() {
            cur.header.outcome = record.outcome();
            cur.header.left_world = record.left_world;
            self.finished = self.current.take();
        }
    }

    /// The last finished episode (or the one a reset cut off), once.
    pub fn take_finished(&mut self) -> Option<RecordedEpisode> {
        self.finished.take()
    }

    /// The running episode so far, ended here (for a recording that stops mid-episode).
    pub fn take_partial(&mut self) -> Option<RecordedEpisode> {
        self.current.take()
    }
}

/// The header of the episode `env` was just reset into (with `seed`), index and start time
/// 0, no outcome yet, and its bodies' state at step 0: what a recording and a live view
/// start an episode with.
pub fn header_at_reset(
    env: &mut Env,
    seed: Option<u64>,
    policy: &str,
    policy_sha256: Option<String>,
    attachment: &str,
) -> (EpisodeMsg, Vec<crate::state::BodyState>) {
    let bodies = env.body_states();
    let world = env.world_mut();
    let mut halves: Vec<(BodyId, [f32; 2])> = Vec::new();
    if let Some(mut q) = world.try_query::<(Has<Gripper>, Has<GoalObject>, Option<&Clutter>, &HalfExtents)>() {
        halves = q.iter(world).filter_map(|(g, o, c, h)| Some((BodyId::of(g, o, c)?, [h.0.x, h.0.y]))).collect();
    }
    let infos =
        bodies.iter().map(|b| BodyInfo { name: b.name, half: halves.iter().find(|(n, _)| *n == b.name).map(|(_, h)| *h).unwrap_or([25.0, 40.0]) }).collect();
    let target = {
        let mut q = world.query::<(&Transform, &Target)>();
        q.iter(world).next().map(|(t, tg)| [t.translation.x, t.translation.y, tg.radius]).unwrap_or([0.0; 3])
    };
    let palette = world.get_resource::<EpisodeParams>().map(|p| p.palette).unwrap_or_default();
    let curriculum = world.get_resource::<CurriculumState>().copied();
    let header = EpisodeMsg {
        episode: 0,
        seed,
        level: env.level().name.clone(),
        level_attachment: attachment.to_owned(),
        config: env.config().clone(),
        curriculum,
        policy: policy.to_owned(),
        policy_sha256,
        start_time_ns: 0,
        steps: 0,
        outcome: None,
        left_world: None,
        episode_return: 0.0,
        palette,
        bodies: infos,
        target,
        raster: Some(raster_fingerprint().to_owned()),
    };
    (header, bodies)
}
