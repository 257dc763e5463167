//! Policies: what chooses the gripper's actions. [`RandomPolicy`] (the SPEC §9 baseline)
//! and ONNX policies exported from Stable-Baselines3 ([`onnx`]).
//!
//! A policy acts on a batch: the observations of every environment a worker steps go
//! through one call per agent step. Every random draw comes from the per-episode RNG the
//! caller passes, so evaluation stays deterministic.

pub mod expert;
pub mod onnx;
pub mod onnx_check;
pub mod select;

use crate::config::EnvConfig;
use crate::env::Env;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

pub use expert::{Expert, ExpertPolicy};
pub use onnx::{OnnxPolicy, PolicyError, Selection};

/// What a policy keeps for one environment from one call to the next: the expert's loop
/// memory and scratch physics (nothing, for a stateless policy). It travels with its
/// environment, as the episode's random stream does, so whichever worker's policy decides
/// for an environment, it decides the same.
#[derive(Default)]
pub struct Memory {
    expert: Option<Box<Expert>>,
}

/// One environment of a batch: what a policy decides from, and what it may change.
pub struct Member<'a> {
    /// The environment: a pixel policy reads `env.observation()`; a privileged one (the
    /// expert) reads the world.
    pub env: &'a Env,
    /// The random stream of the episode it runs.
    pub rng: &'a mut ChaCha8Rng,
    /// The policy's memory of this environment.
    pub memory: &'a mut Memory,
}

/// Chooses actions for a batch of environments.
pub trait Policy: Send {
    /// Writes one action (0..=3) per member of the batch into `actions`, in order.
    fn act(&mut self, batch: &mut [Member<'_>], actions: &mut Vec<u8>) -> Result<(), PolicyError>;
}

/// Uniformly random actions.
#[derive(Debug, Default, Clone, Copy)]
pub struct RandomPolicy;

impl Policy for RandomPolicy {
    fn act(&mut self, batch: &mut [Member<'_>], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        actions.clear();
        actions.extend(batch.iter_mut().map(|m| m.rng.random_range(0..4u8)));
        Ok(())
    }
}

/// A policy as named on the command line: `random`, `expert` or a path to an `.onnx` file.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicySpec {
    /// [`RandomPolicy`].
    Random,
    /// [`ExpertPolicy`], the privileged controller.
    Expert,
    /// An exported model and how to pick actions from its outputs.
    Onnx {
        /// The model file.
        path: PathBuf,
        /// Greedy, sampled or ε-greedy.
        selection: Selection,
    },
}

impl PolicySpec {
    /// Parses `random`, `expert` or a model path.
    pub fn parse(text: &str, selection: Selection) -> PolicySpec {
        match text {
            "random" => PolicySpec::Random,
            "expert" => PolicySpec::Expert,
            _ => PolicySpec::Onnx { path: PathBuf::from(text), selection },
        }
    }

    /// The name shown in reports: `random`, or the model's file stem.
    pub fn label(&self) -> String {
        match self {
            PolicySpec::Random => "random".into(),
            PolicySpec::Expert => "expert".into(),
            PolicySpec::Onnx { path, .. } => path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| path.display().to_string()),
        }
    }

    /// Resolves the policy once per run: a model file is read, hashed and checked against
    /// the level here (`level_name` None: against the config only, not the model's
    /// `bge.level`), so that every worker's [`LoadedPolicy::instantiate`] builds its session
    /// from the same bytes. Returns it and any warnings (a model without metadata).
    pub fn resolve(&self, config: &EnvConfig, level_name: Option<&str>) -> Result<(LoadedPolicy, Vec<String>), PolicyError> {
        match self {
            PolicySpec::Random | PolicySpec::Expert => Ok((LoadedPolicy { spec: self.clone(), model: None }, Vec::new())),
            PolicySpec::Onnx { path, .. } => self.resolve_bytes(onnx::read_model(path)?, config, level_name),
        }
    }

    /// [`PolicySpec::resolve`] for a model whose bytes were read elsewhere (sent with a task
    /// of a distributed evaluation, where no file system is shared): the spec's path names
    /// the model in messages and reports. `random` and `expert` ignore the bytes.
    pub fn resolve_bytes(&self, bytes: Vec<u8>, config: &EnvConfig, level_name: Option<&str>) -> Result<(LoadedPolicy, Vec<String>), PolicyError> {
        match self {
            PolicySpec::Random | PolicySpec::Expert => Ok((LoadedPolicy { spec: self.clone(), model: None }, Vec::new())),
            PolicySpec::Onnx { path, selection } => {
                let sha256 = crate::util::sha256_hex(&bytes);
                let warnings = OnnxPolicy::from_bytes(path, &bytes, sha256.clone(), *selection)?.check(config, level_name)?;
                Ok((LoadedPolicy { spec: self.clone(), model: Some(std::sync::Arc::new((bytes, sha256))) }, warnings))
            }
        }
    }

    /// The agents of an evaluation (`bge eval --policy P…`): the policies asked for, then,
    /// unless `no_baseline`, the references every table carries where they are not already
    /// among them: the privileged expert (the upper bound) and the random baseline (SPEC §9).
    pub fn agents(policies: &[String], selection: Selection, no_baseline: bool) -> Vec<PolicySpec> {
        let mut specs: Vec<PolicySpec> = policies.iter().map(|p| PolicySpec::parse(p, selection)).collect();
        if !no_baseline {
            for r in [PolicySpec::Expert, PolicySpec::Random] {
                if !specs.contains(&r) {
                    specs.push(r);
                }
            }
        }
        specs
    }

    /// Environments a worker steps together for this policy unless told otherwise: 8 for a
    /// model (batched inference), 1 for the others.
    pub fn default_batch(&self) -> usize {
        if matches!(self, PolicySpec::Onnx { .. }) { 8 } else { 1 }
    }

    /// Resolves and instantiates the policy in one go (one environment's driver).
    pub fn load(&self, config: &EnvConfig, level_name: Option<&str>) -> Result<(Box<dyn Policy>, Vec<String>), PolicyError> {
        let (loaded, warnings) = self.resolve(config, level_name)?;
        Ok((loaded.instantiate()?, warnings))
    }
}

/// A policy resolved for a run ([`PolicySpec::resolve`]): a model's bytes and sha256 are
/// held once and shared by every worker.
#[derive(Clone)]
pub struct LoadedPolicy {
    spec: PolicySpec,
    /// A model's bytes and their sha256.
    model: Option<std::sync::Arc<(Vec<u8>, String)>>,
}

impl LoadedPolicy {
    /// The name shown in reports ([`PolicySpec::label`]).
    pub fn label(&self) -> String {
        self.spec.label()
    }

    /// What the policy is, for reports and recordings: `random`, `expert` or the model's
    /// path, and the model file's sha256.
    pub fn identity(&self) -> (String, Option<String>) {
        match (&self.spec, &self.model) {
            (PolicySpec::Onnx { path, .. }, Some(m)) => (path.display().to_string(), Some(m.1.clone())),
            (spec, _) => (spec.label(), None),
        }
    }

    /// The model file's bytes, as read and checked once (None for `random` and `expert`):
    /// what a distributed evaluation sends with its tasks.
    pub fn model_bytes(&self) -> Option<&[u8]> {
        self.model.as_ref().map(|m| m.0.as_slice())
    }

    /// A policy of its own for one worker (a model's session built from the shared bytes).
    pub fn instantiate(&self) -> Result<Box<dyn Policy>, PolicyError> {
        match (&self.spec, &self.model) {
            (PolicySpec::Onnx { path, selection }, Some(m)) => Ok(Box::new(OnnxPolicy::from_bytes(path, &m.0, m.1.clone(), *selection)?)),
            (PolicySpec::Onnx { path, .. }, None) => {
                Err(PolicyError::Io { path: path.clone(), error: std::sync::Arc::new(std::io::Error::other("the model was not read")) })
            }
            (PolicySpec::Expert, _) => Ok(Box::new(ExpertPolicy)),
            (PolicySpec::Random, _) => Ok(Box::new(RandomPolicy)),
        }
    }
}
