//! Re-simulation of a recording (`bge verify`): every recorded episode replayed from its
//! level, seed and actions and compared bit for bit with what the file says happened.
//! "Identical" means every claim of the file was checked: the layout of its messages
//! (headers numbered 0, 1, 2… in order, each step under its own episode's header), each
//! header's every field (the level, its attachment and config, the bodies, the target and
//! palette, the step count, return and outcome, the start time), every step record, state
//! and observation frame, and with a policy, every action and the policy's identity.

use crate::env::Env;
use crate::level::Level;
use crate::policy::{LoadedPolicy, Member, Memory, Policy};
use crate::record::read::Recording;
use crate::record::{EpisodeMsg, EpisodeRecorder};
use std::path::PathBuf;

/// A recording that could not be re-simulated at all (a difference found is not an error:
/// it is [`resimulate_with`]'s `Ok(Err(..))`).
#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    /// A header names a level attachment the file does not have.
    #[error("{file}: episode {episode}: the level attachment {name} is missing")]
    MissingAttachment {
        /// The recording.
        file: PathBuf,
        /// The episode.
        episode: u64,
        /// The attachment's name.
        name: String,
    },
    /// A step after the reset has no action.
    #[error("{file}: episode {episode}: step {step} has no action")]
    NoAction {
        /// The recording.
        file: PathBuf,
        /// The episode.
        episode: u64,
        /// The step.
        step: usize,
    },
    /// The level attachment does not read.
    #[error(transparent)]
    Level(Box<crate::level::LevelError>),
    /// The environment could not be made, reset or stepped (`at`: `""`, `": reset"` or
    /// `": step N"`).
    #[error("{file}: episode {episode}{at}: {error}")]
    Env {
        /// The recording.
        file: PathBuf,
        /// The episode.
        episode: u64,
        /// Where in it.
        at: String,
        /// The cause.
        #[source]
        error: Box<crate::env::EnvError>,
    },
    /// The policy checked against the actions failed to run.
    #[error("{file}: episode {episode}: step {step}: the policy: {error}")]
    Policy {
        /// The recording.
        file: PathBuf,
        /// The episode.
        episode: u64,
        /// The step.
        step: usize,
        /// The cause.
        #[source]
        error: Box<crate::policy::PolicyError>,
    },
}

/// What [`resimulate`] re-simulated.
#[derive(Debug, Default)]
pub struct Checked {
    /// Episodes re-simulated in full (from the reset to the step that ended them).
    pub episodes: usize,
    /// Agent steps re-simulated (rewards, flags and every body's pose and velocity).
    pub steps: usize,
    /// An episode the file's early end cut off: its index and the steps it has (those
    /// were re-simulated too).
    pub cut_off: Option<(u64, usize)>,
    /// The cut-off episode was stopped by its recorder (its header has no outcome), not by
    /// the file ending early.
    pub stopped: bool,
    /// Actions checked against the policy (`bge verify --policy`).
    pub actions: usize,
    /// Episodes whose observation frames were not compared: drawn by another raster than
    /// this build's, or with no raster stamp (recorded before stamps).
    pub frames_unchecked: usize,
}

/// The policy a recording claims to be driven by, for [`resimulate_with`]: every recorded
/// action must be the one it chooses (with the episode's own random stream, as `bge eval`
/// draws it) and its identity (`random`, `expert`, a model's sha256) the header's.
pub struct PolicyCheck {
    policy: Box<dyn Policy>,
    /// `random`, `expert` or a model's path, and the model's sha256.
    identity: (String, Option<String>),
}

impl PolicyCheck {
    /// A policy resolved for a run ([`crate::policy::PolicySpec::resolve`]).
    pub fn new(loaded: &LoadedPolicy) -> Result<PolicyCheck, crate::policy::PolicyError> {
        Ok(PolicyCheck { policy: loaded.instantiate()?, identity: loaded.identity() })
    }

    /// Whether the header names this policy: a model by its sha256 (its path may be given
    /// another way), `random` and `expert` by name.
    fn matches(&self, h: &EpisodeMsg) -> Result<(), String> {
        let (name, sha) = &self.identity;
        let ok = match sha {
            Some(sha) => h.policy_sha256.as_deref() == Some(sha.as_str()),
            None => h.policy == *name && h.policy_sha256.is_none(),
        };
        if ok {
            return Ok(());
        }
        let said = match &h.policy_sha256 {
            Some(s) => format!("{} (sha256 {s})", h.policy),
            None => h.policy.clone(),
        };
        let given = match sha {
            Some(s) => format!("{name} (sha256 {s})"),
            None => name.clone(),
        };
        Err(format!("episode {}: the header says the policy is {said}; --policy is {given}", h.episode))
    }
}

/// [`resimulate_with`] without a policy: the actions are taken as recorded.
pub fn resimulate(rec: &Recording) -> Result<Result<Checked, String>, VerifyError> {
    resimulate_with(rec, None)
}

/// The nanoseconds of a physics frame in a recording's log time.
const NS_PER_FRAME: u64 = 20_000_000;

/// A header field as JSON, for comparing and showing it.
fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Re-simulates every episode of a recording from its level, seed and actions, every
/// recorded step of it. `Ok(Err(difference))` names the first difference, or the first
/// thing that keeps a claim from being checked (no steps, steps without states, a gap in the
/// step numbers, an episode that stops before it ends in a complete file, a header out of
/// place): it never says "identical" about what it did not re-simulate.
pub fn resimulate_with(rec: &Recording, mut policy: Option<&mut PolicyCheck>) -> Result<Result<Checked, String>, VerifyError> {
    if let Some(p) = rec.problems.first() {
        return Ok(Err(p.clone()));
    }
    let mut checked = Checked::default();
    let last = rec.episodes.len().saturating_sub(1);
    let mut start_ns = 0u64;
    for (n, ep) in rec.episodes.iter().enumerate() {
        let h = &ep.header;
        let k = h.episode;
        if k != n as u64 {
            return Ok(Err(format!("episode {n} of the file is numbered {k}")));
        }
        if ep.steps.is_empty() && n == last && rec.truncated {
            // The file is cut right after this header: nothing of the episode to check.
            checked.cut_off = Some((k, 0));
            continue;
        }
        if ep.steps.is_empty() {
            return Ok(Err(format!("episode {k}: no /bge/step and /bge/state messages: nothing to re-simulate")));
        }
        if ep.steps.len() != ep.states.len() {
            return Ok(Err(format!("episode {k}: {} /bge/step messages but {} /bge/state messages", ep.steps.len(), ep.states.len())));
        }
        for (i, (step, state)) in ep.steps.iter().zip(&ep.states).enumerate() {
            if step.record.step as usize != i || state.step as usize != i {
                return Ok(Err(format!(
                    "episode {k}: message {i} is numbered step {} (state {}): a step is missing or repeated",
                    step.record.step, state.step
                )));
            }
        }
        if ep.frames.len() != ep.steps.len() {
            return Ok(Err(format!("episode {k}: {} observation frames for {} steps (one per step, the reset's included)", ep.frames.len(), ep.steps.len())));
        }
        if h.start_time_ns != start_ns {
            return Ok(Err(format!("episode {k}: the header's start time is {} ns; the episodes before it end at {start_ns} ns", h.start_time_ns)));
        }
        if let Some(Err(e)) = policy.as_deref().map(|p| p.matches(h)) {
            return Ok(Err(e));
        }
        // The level: the attachment the header names, named by its own text's hash, of the
        // header's level and with the header's config.
        let file = || rec.path.clone();
        let text = rec.attachments.get(&h.level_attachment).ok_or_else(|| VerifyError::MissingAttachment {
            file: file(),
            episode: k,
            name: h.level_attachment.clone(),
        })?;
        let level =
            Level::parse(text, &PathBuf::from(format!("{}#{}", rec.path.display(), h.level_attachment))).map_err(|e| VerifyError::Level(Box::new(e)))?;
        let want_name = crate::record::level_attachment_name(&level.name, text);
        if h.level_attachment != want_name {
            return Ok(Err(format!("episode {k}: the attachment {} holds a level whose name and text make {want_name}", h.level_attachment)));
        }
        if h.level != level.name {
            return Ok(Err(format!("episode {k}: the header's level is {:?}, its attachment's is {:?}", h.level, level.name)));
        }
        if json(&h.config) != json(&level.config) {
            return Ok(Err(format!(
                "episode {k}: the header's config differs from its level attachment's: header {}, attachment {}",
                json(&h.config),
                json(&level.config)
            )));
        }
        if h.curriculum.is_some() != level.curriculum.is_some() {
            return Ok(Err(format!(
                "episode {k}: the header {} a curriculum state, and its level {} a curriculum",
                if h.curriculum.is_some() { "has" } else { "has no" },
                if level.curriculum.is_some() { "has" } else { "has no" }
            )));
        }
        let Some(seed) = h.seed else {
            return Ok(Err(format!("episode {k}: reset without a seed; it cannot be re-simulated")));
        };
        let env_error = |at: String| move |error| VerifyError::Env { file: file(), episode: k, at, error: Box::new(error) };
        let mut env = Env::new(level).map_err(env_error(String::new()))?;
        if let Some(c) = h.curriculum {
            env.set_curriculum_state(c);
        }
        env.reset(Some(seed)).map_err(env_error(": reset".into()))?;
        // The header the recorder would write for the re-simulated episode.
        let mut again = EpisodeRecorder::new(&env, &h.policy, h.policy_sha256.clone());
        again.after_reset(&mut env, Some(seed));
        // The frames are compared when this build's raster drew them (the stamps agree).
        let same_raster = h.raster.as_deref() == Some(crate::record::episode::raster_fingerprint());
        if !same_raster {
            checked.frames_unchecked += 1;
        }
        let mut rng = crate::eval::action_rng(seed);
        let mut memory = Memory::default();
        let mut actions = Vec::with_capacity(1);
        let mut ended = false;
        for (i, (step, state)) in ep.steps.iter().zip(&ep.states).enumerate() {
            if ended {
                return Ok(Err(format!("episode {k}: step {i} is recorded after the step that ended the episode")));
            }
            let differs = |now: &crate::sim::StepRecord| {
                format!("episode {k}: step {i}: the step record differs: recorded {}, re-simulated {}", json(&step.record), json(now))
            };
            if i == 0 {
                if !env.last_record().same_bits(&step.record) {
                    return Ok(Err(differs(&env.last_record())));
                }
            } else {
                let a = step.record.action.ok_or_else(|| VerifyError::NoAction { file: file(), episode: k, step: i })?;
                if let Some(p) = policy.as_deref_mut() {
                    let mut batch = [Member { env: &env, rng: &mut rng, memory: &mut memory }];
                    p.policy.act(&mut batch, &mut actions).map_err(|error| VerifyError::Policy {
                        file: file(),
                        episode: k,
                        step: i,
                        error: Box::new(error),
                    })?;
                    if actions.first().map(|&x| x as i64) != Some(a as i64) {
                        return Ok(Err(format!("episode {k}: step {i}: the recorded action is {a}; the policy chooses {:?}", actions.first())));
                    }
                    checked.actions += 1;
                }
                let r = env.step(a as i64).map_err(env_error(format!(": step {i}")))?;
                // The whole record, bit for bit: reward, flags, distances, frames.
                if !r.record.same_bits(&step.record) {
                    return Ok(Err(differs(&r.record)));
                }
                again.after_step(&mut env, &r.record);
                ended = r.record.done();
                checked.steps += 1;
            }
            let now = env.body_states();
            if state.bodies.len() != now.len() {
                return Ok(Err(format!("episode {k}: step {i}: {} bodies recorded, {} re-simulated", state.bodies.len(), now.len())));
            }
            for (want, got) in state.bodies.iter().zip(&now) {
                let same = want.name == got.name
                    && want.pose.iter().zip(&got.pose).all(|(a, b)| a.to_bits() == b.to_bits())
                    && want.velocity.iter().zip(&got.velocity).all(|(a, b)| a.to_bits() == b.to_bits());
                if !same {
                    return Ok(Err(format!(
                        "episode {k}: step {i}: body `{}` differs: recorded pose {:?} velocity {:?}, re-simulated pose {:?} velocity {:?}",
                        want.name, want.pose, want.velocity, got.pose, got.velocity
                    )));
                }
            }
            if same_raster && ep.frames[i] != env.newest_frame() {
                return Ok(Err(format!("episode {k}: step {i}: the observation frame differs from the re-simulated one")));
            }
        }
        let stopped_short = !ended;
        if stopped_short {
            // Only the file's last episode can stop short: where the file does, or where the
            // recorder stopped mid-episode and said so (no outcome: `bge play` quit).
            if !(n == last && (rec.truncated || h.outcome.is_none())) {
                return Ok(Err(format!("episode {k}: the recording stops after step {} without the step that ends the episode", ep.steps.len() - 1)));
            }
        }
        // Every field of the header against the re-simulation's. An episode the file's end
        // cut off keeps its header's end claims (steps, return, outcome) unchecked: the
        // steps they count are not in the file.
        let Some(made) = again.take_finished().or_else(|| again.take_partial()) else {
            return Ok(Err(format!("episode {k}: nothing was re-simulated")));
        };
        let m = &made.header;
        let end_unknown = stopped_short && rec.truncated;
        let mut fields: Vec<(&str, String, String)> = vec![
            ("seed", json(&h.seed), json(&m.seed)),
            ("curriculum", json(&h.curriculum), json(&m.curriculum)),
            ("palette", json(&h.palette), json(&m.palette)),
            ("bodies", json(&h.bodies), json(&m.bodies)),
            ("target", json(&h.target), json(&m.target)),
        ];
        if !end_unknown {
            fields.push(("steps", json(&h.steps), json(&m.steps)));
            fields.push(("episode_return", json(&h.episode_return.to_bits()), json(&m.episode_return.to_bits())));
            fields.push(("outcome", json(&h.outcome), json(&m.outcome)));
            fields.push(("left_world", json(&h.left_world.as_ref().map(|l| l.to_string())), json(&m.left_world.as_ref().map(|l| l.to_string()))));
        }
        if let Some((name, said, made)) = fields.into_iter().find(|(_, a, b)| a != b) {
            let show =
                |s: &str| if name == "episode_return" { s.parse::<u32>().map(|b| f32::from_bits(b).to_string()).unwrap_or_default() } else { s.to_owned() };
            return Ok(Err(format!("episode {k}: the header's {name} is {}; the re-simulation's is {}", show(&said), show(&made))));
        }
        let last_frames = ep.steps.last().map_or(0, |s| s.record.frames);
        start_ns = h.start_time_ns + last_frames * NS_PER_FRAME + (h.config.noops as u64 + 1) * NS_PER_FRAME;
        if stopped_short {
            checked.cut_off = Some((k, ep.steps.len() - 1));
            checked.stopped = !rec.truncated;
            continue;
        }
        checked.episodes += 1;
    }
    Ok(Ok(checked))
}
