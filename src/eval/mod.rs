//! Batch evaluation (SPEC §9): N seeded episodes over J worker threads, each worker
//! stepping `batch` environments in lockstep so a policy sees one batch per agent step.
//! Episode `i` is seeded from the run's seed and `i`, and results are kept by index,
//! so they are identical whatever J and the batch size are.

pub mod report;

use crate::env::{CurriculumMode, Env, EnvError};
use crate::level::Level;
use crate::policy::{LoadedPolicy, Member, Memory, PolicyError};
use crate::record::{EncodedEpisode, EpisodeRecorder};
use crate::sim::{LeftWorld, Outcome, StepRecord};
use crate::util::episode_seed;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// How to evaluate.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Episodes.
    pub episodes: usize,
    /// The run's seed.
    pub seed: u64,
    /// Worker threads.
    pub jobs: usize,
    /// Environments per worker, stepped together.
    pub batch: usize,
    /// A curriculum level is evaluated at its final stage (true) or from its first (false).
    pub curriculum_final: bool,
    /// Added to every episode's index in the recording (several agents in one file).
    pub record_offset: u64,
    /// The index of the first episode: the run is episodes `first .. first + episodes` of a
    /// larger one, each reset with the seed `bge eval --seed S` gives that index (a slice,
    /// e.g. one task of a distributed evaluation).
    pub first: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions { episodes: 100, seed: 0, jobs: 1, batch: 1, curriculum_final: true, record_offset: 0, first: 0 }
    }
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode index in the run.
    pub index: usize,
    /// The seed it was reset with (in JSON its decimal string: [`crate::record::u64_text`]).
    #[serde(with = "crate::record::u64_text")]
    pub seed: u64,
    /// Sum of rewards.
    pub reward: f64,
    /// Agent steps.
    pub length: u32,
    /// How it ended.
    pub outcome: Outcome,
    /// Which body left the world, for a failure.
    pub left_world: Option<LeftWorld>,
}

impl EpisodeResult {
    /// Episode `index` (reset with `seed`) as its last step's record sums it up.
    pub fn of(index: usize, seed: u64, last: &StepRecord) -> EpisodeResult {
        EpisodeResult {
            index,
            seed,
            reward: last.episode_return as f64,
            length: last.step,
            outcome: last.outcome().unwrap_or(Outcome::Truncated),
            left_world: last.left_world,
        }
    }
}

/// The metrics of SPEC §9 over a set of episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// Episodes.
    pub episodes: usize,
    /// Mean episodic reward.
    pub mean_reward: f64,
    /// Its standard deviation (population).
    pub std_reward: f64,
    /// Mean episode length.
    pub mean_length: f64,
    /// Its standard deviation (population).
    pub std_length: f64,
    /// Mean reward / mean length.
    pub efficiency: f64,
    /// Fraction of episodes ending in success.
    pub success_rate: f64,
    /// … in failure.
    pub failure_rate: f64,
    /// … truncated.
    pub truncation_rate: f64,
}

fn mean_std(xs: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = xs.clone().count() as f64;
    if n == 0.0 {
        return (0.0, 0.0);
    }
    let m = xs.clone().sum::<f64>() / n;
    let v = xs.map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, v.sqrt())
}

impl Metrics {
    /// The metrics of a set of episodes.
    pub fn of(results: &[EpisodeResult]) -> Metrics {
        let n = results.len();
        let (mean_reward, std_reward) = mean_std(results.iter().map(|r| r.reward));
        let (mean_length, std_length) = mean_std(results.iter().map(|r| r.length as f64));
        let rate = |o: Outcome| if n == 0 { 0.0 } else { results.iter().filter(|r| r.outcome == o).count() as f64 / n as f64 };
        Metrics {
            episodes: n,
            mean_reward,
            std_reward,
            mean_length,
            std_length,
            efficiency: if mean_length > 0.0 { mean_reward / mean_length } else { 0.0 },
            success_rate: rate(Outcome::Success),
            failure_rate: rate(Outcome::Failure),
            truncation_rate: rate(Outcome::Truncated),
        }
    }
}

/// Evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The environment refused.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy could not be loaded or run.
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// The recording could not be written.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
}

/// Where evaluation sends its episodes, and when it stops early.
#[derive(Default, Clone, Copy)]
pub struct EvalSinks<'a> {
    /// Episodes are recorded here, in index order.
    pub recorder: Option<&'a Mutex<crate::record::Recorder>>,
    /// Once set, no new episode starts; running ones finish.
    pub stop: Option<&'a std::sync::atomic::AtomicBool>,
    /// The live view: the episodes of worker 0's first environment are streamed to it
    /// ([`crate::live::LiveFeed`]), one after another as a viewer shows one episode at a time.
    pub live: Option<&'a std::sync::Arc<crate::live::LiveServer>>,
}

/// The action RNG of an episode: a stream of its own, apart from the environment's.
pub fn action_rng(seed: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(1);
    r
}

/// An environment a worker steps, with everything that belongs to its episode (its action
/// stream and the policy's memory of it, so the episode does not depend on its place in
/// the batch).
struct Slot {
    env: Env,
    rng: ChaCha8Rng,
    memory: Memory,
    episode: Option<(usize, u64)>,
    recorder: Option<EpisodeRecorder>,
    live: Option<crate::live::LiveFeed>,
}

/// Runs the evaluation of a policy resolved once for the run ([`crate::policy::PolicySpec::resolve`],
/// which checks it against the level before any thread starts); `on_done` is called once
/// per finished episode (for a progress bar). Returns the episodes in index order.
pub fn evaluate(level: &Level, policy: &LoadedPolicy, opts: &EvalOptions, on_done: &(dyn Fn(&EpisodeResult) + Sync)) -> Result<Vec<EpisodeResult>, EvalError> {
    evaluate_with(level, policy, opts, on_done, EvalSinks::default())
}

/// [`evaluate`], recording episodes and/or stopping early.
pub fn evaluate_with(
    level: &Level,
    policy: &LoadedPolicy,
    opts: &EvalOptions,
    on_done: &(dyn Fn(&EpisodeResult) + Sync),
    sinks: EvalSinks<'_>,
) -> Result<Vec<EpisodeResult>, EvalError> {
    use crate::limits::{MAX_BATCH, MAX_EPISODES, MAX_JOBS};
    EnvError::check_count("the number of episodes", opts.episodes as u64, MAX_EPISODES)?;
    EnvError::check_count("the first episode's index plus the number of episodes", opts.first.saturating_add(opts.episodes) as u64, MAX_EPISODES)?;
    EnvError::check_count("the number of jobs", opts.jobs as u64, MAX_JOBS)?;
    EnvError::check_count("the batch size", opts.batch as u64, MAX_BATCH)?;
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::with_capacity(opts.episodes));
    let first_error: Mutex<Option<EvalError>> = Mutex::new(None);
    let jobs = opts.jobs.min(opts.episodes);
    // No more environments per worker than it can have episodes for.
    let opts = &EvalOptions { jobs, batch: opts.batch.min(opts.episodes.div_ceil(jobs)), ..opts.clone() };
    let fail = |e: EvalError| {
        first_error.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
        next.store(usize::MAX / 2, Ordering::SeqCst);
    };
    std::thread::scope(|s| {
        // Recording: the workers serialise their episodes and hand them to one writer
        // thread (compression and file writes), so no worker waits for another's writes;
        // the channel's bound keeps what waits in memory to a few episodes.
        let (tx, rx) = std::sync::mpsc::sync_channel::<(u64, EncodedEpisode)>(2 * jobs);
        if let Some(rec) = sinks.recorder {
            let fail = &fail;
            s.spawn(move || {
                for (k, ep) in rx {
                    if let Err(e) = rec.lock().unwrap_or_else(|p| p.into_inner()).submit_encoded(k, ep) {
                        fail(e.into());
                        return;
                    }
                }
            });
        }
        for w in 0..jobs {
            let tx = sinks.recorder.is_some().then(|| tx.clone());
            let fail = &fail;
            let (next, results) = (&next, &results);
            s.spawn(move || {
                if let Err(e) = worker(w, level, policy, opts, next, results, on_done, sinks, tx) {
                    fail(e);
                }
            });
        }
        drop(tx);
    });
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|r| r.index);
    Ok(results)
}

#[allow(clippy::too_many_arguments)]
fn worker(
    w: usize,
    level: &Level,
    spec: &LoadedPolicy,
    opts: &EvalOptions,
    next: &AtomicUsize,
    results: &Mutex<Vec<EpisodeResult>>,
    on_done: &(dyn Fn(&EpisodeResult) + Sync),
    sinks: EvalSinks<'_>,
    recording: Option<std::sync::mpsc::SyncSender<(u64, EncodedEpisode)>>,
) -> Result<(), EvalError> {
    let mut policy = spec.instantiate()?;
    let (policy_name, sha) = spec.identity();
    let mode = if opts.curriculum_final { CurriculumMode::Final } else { CurriculumMode::Progress };
    // Gives the slot the next episode, if any is left; false when none is.
    let take = |slot: &mut Slot| -> Result<bool, EvalError> {
        let stopped = sinks.stop.is_some_and(|s| s.load(Ordering::SeqCst));
        let i = if stopped { usize::MAX } else { next.fetch_add(1, Ordering::SeqCst) };
        if i >= opts.episodes {
            return Ok(false); // the caller drops the slot
        }
        let i = opts.first + i;
        let seed = episode_seed(opts.seed, i as u64);
        slot.env.set_curriculum_mode(mode);
        slot.env.reset(Some(seed))?;
        if let Some(rec) = &mut slot.recorder {
            rec.after_reset(&mut slot.env, Some(seed));
        }
        if let Some(live) = &mut slot.live {
            live.after_reset(&mut slot.env, opts.record_offset + (i - opts.first) as u64, Some(seed));
        }
        slot.rng = action_rng(seed);
        slot.episode = Some((i, seed));
        Ok(true)
    };
    let mut slots = Vec::with_capacity(opts.batch);
    for b in 0..opts.batch {
        let env = Env::new(level.clone())?;
        let recorder = sinks.recorder.is_some().then(|| EpisodeRecorder::new(&env, &policy_name, sha.clone()));
        let live = sinks.live.filter(|_| w == 0 && b == 0).map(|server| crate::live::LiveFeed::new(server.clone(), &env, &policy_name, sha.clone()));
        let mut slot = Slot { env, rng: action_rng(0), memory: Memory::default(), episode: None, recorder, live };
        if take(&mut slot)? {
            slots.push(slot);
        }
    }
    // One agent step of every environment this worker holds: the policy decides for all of
    // them in one batched call (each episode's RNG and policy memory travel with its
    // environment, so every draw belongs to its episode whatever the batch), then each
    // steps. A finished episode's environment takes the next one; once there is none, it
    // leaves the batch.
    let (mut actions, mut finished) = (Vec::new(), Vec::new());
    while !slots.is_empty() {
        {
            let mut batch: Vec<Member<'_>> = slots.iter_mut().map(|s| Member { env: &s.env, rng: &mut s.rng, memory: &mut s.memory }).collect();
            policy.act(&mut batch, &mut actions)?;
        }
        finished.clear();
        for (k, (slot, &a)) in slots.iter_mut().zip(&actions).enumerate() {
            let r = slot.env.step(a as i64)?;
            if let Some(rec) = &mut slot.recorder {
                rec.after_step(&mut slot.env, &r.record);
            }
            if let Some(live) = &mut slot.live {
                live.after_step(&mut slot.env, &r.record);
            }
            if r.record.done() {
                finished.push(k);
            }
        }
        // From the back, so that removing one leaves the indices still to visit in place.
        for &k in finished.iter().rev() {
            let slot = &mut slots[k];
            let (index, seed) = slot.episode.unwrap_or((0, 0));
            let result = EpisodeResult::of(index, seed, &slot.env.last_record());
            if let (Some(tx), Some(ep)) = (&recording, slot.recorder.as_mut().and_then(|r| r.take_finished())) {
                // Serialise here, in parallel; the writer thread orders and writes.
                // The recorder orders its episodes from 0: the index within this run.
                let k = opts.record_offset + (index - opts.first) as u64;
                if tx.send((k, ep.encode(k))).is_err() {
                    return Ok(()); // the writer stopped on an error, which it reported
                }
            }
            on_done(&result);
            results.lock().unwrap_or_else(|p| p.into_inner()).push(result);
            if !take(slot)? {
                slots.remove(k);
            }
        }
    }
    Ok(())
}
