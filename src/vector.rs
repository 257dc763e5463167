//! Many [`Env`]s stepped together across threads, writing observations straight into one
//! caller-owned buffer (the Python binding's preallocated numpy array).

use crate::env::{CurriculumMode, Env, EnvError, Info};
use crate::level::Level;

/// What happens to an environment whose episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autoreset {
    /// Gymnasium 1.x's default: the next `step` resets it (reward 0, no flags) instead of stepping.
    NextStep,
    /// Stable-Baselines3's: it is reset within the same step; the final observation is
    /// written to the `final_obs` buffer.
    SameStep,
}

/// The per-step outputs, one row per environment.
pub struct StepOut<'a> {
    /// `[n, C, 84, 84]` observations.
    pub obs: &'a mut [u8],
    /// Rewards.
    pub rewards: &'a mut [f32],
    /// Terminated flags.
    pub terminated: &'a mut [bool],
    /// Truncated flags.
    pub truncated: &'a mut [bool],
    /// With [`Autoreset::SameStep`]: the observation each ended episode ended on.
    pub final_obs: Option<&'a mut [u8]>,
}

/// One environment's slot.
struct Slot {
    env: Env,
    /// Its episode ended in the last step (NextStep mode resets it on the next).
    pending_reset: bool,
    /// The info of its last step or reset.
    info: Option<Info>,
    /// Whether the last step reset it (so the info belongs to a new episode).
    was_reset: bool,
    /// With SameStep: the info of the step that ended the episode.
    final_info: Option<Info>,
    /// With SameStep: the state vector the episode ended on (valid while `final_info` is).
    final_state: Vec<f32>,
    /// The expert that labels this env's states (its scratch physics is made on first use).
    expert: crate::policy::Expert,
}

/// A vector of environments over one level.
pub struct VectorEnv {
    slots: Vec<Slot>,
    /// `threads - 1` workers; the calling thread does one share itself (no pool for 1 thread).
    pool: Option<rayon::ThreadPool>,
    threads: usize,
    mode: Autoreset,
    obs_len: usize,
}

impl VectorEnv {
    /// `n` environments of `level`, stepped by `threads` worker threads.
    pub fn new(level: &Level, n: usize, threads: usize, mode: Autoreset, curriculum: CurriculumMode) -> Result<VectorEnv, EnvError> {
        EnvError::check_count("the number of environments", n as u64, crate::limits::MAX_VECTOR_ENVS)?;
        let mut slots = Vec::with_capacity(n);
        for _ in 0..n {
            let mut env = Env::new(level.clone())?;
            env.set_curriculum_mode(curriculum);
            let final_state = vec![0.0; env.state_len()];
            slots.push(Slot { env, pending_reset: false, info: None, was_reset: false, final_info: None, final_state, expert: crate::policy::Expert::new() });
        }
        let threads = threads.clamp(1, n.max(1));
        let pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads - 1)
                    .thread_name(|i| format!("bge-vector-{i}"))
                    .build()
                    .map_err(|e| EnvError::Config(crate::config::ConfigError::new("threads", e.to_string())))?,
            )
        } else {
            None
        };
        let c = level.config.clone();
        Ok(VectorEnv { slots, pool, threads, mode, obs_len: c.obs_channels() * 84 * 84 })
    }

    /// Environments.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Values in one observation.
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// The environments (e.g. for their configs).
    pub fn env(&self, i: usize) -> &Env {
        &self.slots[i].env
    }

    /// Resets every environment (`seeds[i]` as in [`Env::reset`]) and writes the observations.
    pub fn reset(&mut self, seeds: &[Option<u64>], obs: &mut [u8]) -> Result<(), EnvError> {
        let n = self.obs_len;
        let mut items: Vec<_> = self.slots.iter_mut().zip(obs.chunks_exact_mut(n)).enumerate().collect();
        run_each(self.pool.as_ref(), self.threads, &mut items, |(i, (slot, out))| {
            let info = slot.env.reset(seeds.get(*i).copied().flatten())?;
            out.copy_from_slice(slot.env.observation());
            slot.info = Some(info);
            slot.pending_reset = false;
            slot.was_reset = true;
            slot.final_info = None;
            Ok(())
        })
    }

    /// Steps every environment with its action, autoresetting as the mode says.
    pub fn step(&mut self, actions: &[i64], out: StepOut<'_>) -> Result<(), EnvError> {
        let n = self.obs_len;
        let mode = self.mode;
        if actions.len() != self.slots.len() {
            return Err(EnvError::Config(crate::config::ConfigError::new(
                "actions",
                format!("expected {} actions, one per environment, found {}", self.slots.len(), actions.len()),
            )));
        }
        // Refuse a bad action before any environment moves.
        if let Some(&a) = actions.iter().find(|a| !(0..4).contains(*a)) {
            return Err(EnvError::InvalidAction(a));
        }
        if self.slots.iter().any(|s| s.env.needs_reset() && !(mode == Autoreset::NextStep && s.pending_reset)) {
            return Err(EnvError::NeedsReset);
        }
        let StepOut { obs, rewards, terminated, truncated, final_obs } = out;
        let mut dummy = Vec::new();
        let final_obs: &mut [u8] = match final_obs {
            Some(f) => f,
            None => {
                dummy.resize(obs.len(), 0);
                &mut dummy
            }
        };
        let mut items: Vec<_> = self
            .slots
            .iter_mut()
            .zip(obs.chunks_exact_mut(n))
            .zip(final_obs.chunks_exact_mut(n))
            .zip(rewards.iter_mut())
            .zip(terminated.iter_mut().zip(truncated.iter_mut()))
            .zip(actions.iter())
            .collect();
        run_each(self.pool.as_ref(), self.threads, &mut items, |(((((slot, o), fo), r), (te, tr)), a)| {
            let a = **a;
            slot.final_info = None;
            if mode == Autoreset::NextStep && slot.pending_reset {
                let info = slot.env.reset(None)?;
                o.copy_from_slice(slot.env.observation());
                **r = 0.0;
                **te = false;
                **tr = false;
                slot.info = Some(info);
                slot.pending_reset = false;
                slot.was_reset = true;
                return Ok(());
            }
            let res = slot.env.step(a)?;
            **r = res.record.reward;
            **te = res.record.terminated;
            **tr = res.record.truncated;
            slot.was_reset = false;
            if res.record.done() {
                match mode {
                    Autoreset::NextStep => {
                        o.copy_from_slice(slot.env.observation());
                        slot.pending_reset = true;
                        slot.info = Some(res.info);
                    }
                    Autoreset::SameStep => {
                        fo.copy_from_slice(slot.env.observation());
                        slot.env.write_state(&mut slot.final_state);
                        slot.final_info = Some(res.info);
                        let info = slot.env.reset(None)?;
                        o.copy_from_slice(slot.env.observation());
                        slot.info = Some(info);
                    }
                }
            } else {
                o.copy_from_slice(slot.env.observation());
                slot.info = Some(res.info);
            }
            Ok(())
        })
    }

    /// The info of each environment's last step or reset.
    pub fn infos(&self) -> impl Iterator<Item = Option<&Info>> {
        self.slots.iter().map(|s| s.info.as_ref())
    }

    /// With SameStep: the info of the step that ended each environment's episode, if it ended.
    pub fn final_infos(&self) -> impl Iterator<Item = Option<&Info>> {
        self.slots.iter().map(|s| s.final_info.as_ref())
    }

    /// Whether each environment's last step was an autoreset (NextStep mode).
    pub fn was_reset(&self) -> impl Iterator<Item = bool> + '_ {
        self.slots.iter().map(|s| s.was_reset)
    }

    /// Turns every environment's pixel observation on or off ([`Env::set_pixels`]).
    pub fn set_pixels(&mut self, on: bool) {
        for s in &mut self.slots {
            s.env.set_pixels(on);
        }
    }

    /// Values in one environment's state vector.
    pub fn state_len(&self) -> usize {
        self.slots.first().map(|s| s.env.state_len()).unwrap_or(0)
    }

    /// Writes every environment's state vector into `out`, `[n, state_len]` C-order.
    pub fn write_states(&mut self, out: &mut [f32]) {
        let d = self.state_len();
        for (s, row) in self.slots.iter_mut().zip(out.chunks_exact_mut(d.max(1))) {
            s.env.write_state(row);
        }
    }

    /// With SameStep: the state vector each environment's episode ended on in the last step,
    /// into `out` (`[n, D]`); rows of environments whose episode did not end are left as
    /// they are.
    pub fn write_final_states(&self, out: &mut [f32]) {
        let d = self.state_len();
        for (s, row) in self.slots.iter().zip(out.chunks_exact_mut(d.max(1))) {
            if s.final_info.is_some() {
                row.copy_from_slice(&s.final_state);
            }
        }
    }

    /// Values in one environment's flat snapshot ([`crate::state::flat_len`]).
    pub fn snapshot_len(&self) -> usize {
        self.slots.first().map(|s| crate::state::flat_len(s.env.config())).unwrap_or(0)
    }

    /// Writes every environment's current snapshot and friction as flat rows into `out`
    /// (`[n, snapshot_len]`; [`crate::state::Snapshot::write_flat`]); rows of environments
    /// not yet reset are zero.
    pub fn write_snapshots(&self, out: &mut [f32]) {
        let d = self.snapshot_len();
        for (s, row) in self.slots.iter().zip(out.chunks_exact_mut(d.max(1))) {
            match s.env.snapshot() {
                Some(snap) => snap.write_flat(s.env.friction_coeff(), row),
                None => row.fill(0.0),
            }
        }
    }

    /// Starts environment `i`'s episode anew from a flat snapshot (a state a demonstration
    /// visited, say): the bodies are put where it says and the episode's bookkeeping
    /// restarts there, as after a reset ([`Env::restore`]); its observation is written into
    /// `obs` (that environment's row of the `[n, …]` buffer). The row is checked first, so
    /// a bad one changes nothing.
    pub fn restore(&mut self, i: usize, flat: &[f32], obs: &mut [u8]) -> Result<(), EnvError> {
        let n = self.obs_len;
        let count = self.slots.len();
        let slot = self
            .slots
            .get_mut(i)
            .ok_or_else(|| EnvError::Config(crate::config::ConfigError::new("index", format!("no environment {i} (there are {count})"))))?;
        let (snap, friction) = crate::state::Snapshot::from_flat(flat, slot.env.config().clutter_items)
            .map_err(|e| EnvError::Config(crate::config::ConfigError::new("snapshot", e)))?;
        slot.env.restore(&snap, friction);
        obs[i * n..(i + 1) * n].copy_from_slice(slot.env.observation());
        slot.info = Some(slot.env.info());
        slot.pending_reset = false;
        Ok(())
    }

    /// Environment `i`'s state ([`Env::save_state`]); `None` when there is no environment `i`.
    pub fn save_state(&self, i: usize) -> Option<crate::sim::exact::SimState> {
        self.slots.get(i).map(|s| s.env.save_state())
    }

    /// Loads a state into environment `i` ([`Env::load_state`]): it continues exactly as
    /// the environment that saved it. Its observation is written into `obs` (its row of the
    /// `[n, …]` buffer); an episode the state has ended waits for the next step's autoreset.
    pub fn load_state(&mut self, i: usize, state: &crate::sim::exact::SimState, obs: &mut [u8]) -> Result<(), EnvError> {
        let n = self.obs_len;
        let count = self.slots.len();
        let slot = self
            .slots
            .get_mut(i)
            .ok_or_else(|| EnvError::Config(crate::config::ConfigError::new("index", format!("no environment {i} (there are {count})"))))?;
        slot.env.load_state(state)?;
        obs[i * n..(i + 1) * n].copy_from_slice(slot.env.observation());
        slot.info = Some(slot.env.info());
        slot.pending_reset = slot.env.needs_reset();
        Ok(())
    }

    /// The privileged expert's action for every environment's current state (what a
    /// student is labelled with in DAgger); one per environment.
    pub fn expert_actions(&mut self, out: &mut [i64]) -> Result<(), EnvError> {
        let mut items: Vec<_> = self.slots.iter_mut().zip(out.iter_mut()).collect();
        run_each(self.pool.as_ref(), self.threads, &mut items, |(slot, a)| {
            **a = slot.expert.action(&slot.env).index() as i64;
            Ok(())
        })
    }

    /// The privileged expert's action for environment `i` alone (the others' experts and
    /// their loop memories are not touched); `None` when there is no environment `i`.
    pub fn expert_action(&mut self, i: usize) -> Option<i64> {
        let slot = self.slots.get_mut(i)?;
        Some(slot.expert.action(&slot.env).index() as i64)
    }

    /// Sets how far every environment's expert looks ahead (0: the reactive controller
    /// alone; see [`crate::policy::Expert::horizon`]).
    pub fn set_expert_horizon(&mut self, horizon: usize) {
        for slot in &mut self.slots {
            slot.expert.horizon = horizon;
        }
    }

    /// The expert's rollout score of each action for every environment's current state
    /// (`out` is `[N, 4]` row-major; see [`crate::policy::Expert::scores`]).
    pub fn expert_scores(&mut self, out: &mut [f32]) -> Result<(), EnvError> {
        let mut items: Vec<_> = self.slots.iter_mut().zip(out.chunks_exact_mut(4)).collect();
        run_each(self.pool.as_ref(), self.threads, &mut items, |(slot, row)| {
            row.copy_from_slice(&slot.expert.scores(&slot.env));
            Ok(())
        })
    }

    /// The full 800 × 800 RGB frame of environment `i`.
    pub fn render(&mut self, i: usize) -> Option<Vec<u8>> {
        self.slots.get_mut(i).and_then(|s| s.env.render())
    }
}

/// Runs `f` on every item on `threads` threads (the calling thread and the pool's
/// workers). Items are handed out one at a time from a shared queue rather than in fixed
/// shares: an env that resets (its no-ops cost a dozen steps) would otherwise keep the
/// other threads waiting at the lockstep barrier. Each item is independent, so the order
/// does not change any result; the error reported is the lowest-indexed item's.
fn run_each<T: Send>(
    pool: Option<&rayon::ThreadPool>,
    threads: usize,
    items: &mut [T],
    f: impl Fn(&mut T) -> Result<(), EnvError> + Sync,
) -> Result<(), EnvError> {
    let Some(pool) = pool else {
        return items.iter_mut().try_for_each(&f);
    };
    let first_error: std::sync::Mutex<Option<(usize, EnvError)>> = std::sync::Mutex::new(None);
    let queue = std::sync::Mutex::new(items.iter_mut().enumerate());
    let work = || {
        loop {
            let next = queue.lock().unwrap_or_else(|p| p.into_inner()).next();
            let Some((i, item)) = next else { break };
            if let Err(e) = f(item) {
                let mut slot = first_error.lock().unwrap_or_else(|p| p.into_inner());
                if slot.as_ref().is_none_or(|(j, _)| i < *j) {
                    *slot = Some((i, e));
                }
            }
        }
    };
    pool.in_place_scope(|s| {
        for _ in 1..threads.max(1) {
            s.spawn(|_| work());
        }
        work();
    });
    match first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        Some((_, e)) => Err(e),
        None => Ok(()),
    }
}
