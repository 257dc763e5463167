//! Policies: what chooses the gripper's actions. [`RandomPolicy`] (the SPEC §9 baseline)
//! and ONNX policies exported from Stable-Baselines3 ([`onnx`]).
//!
//! A policy acts on a batch: the observations of every environment a worker steps go
//! through one call per agent step. Every random draw comes from the per-episode RNG the
//! caller passes, so evaluation stays deterministic.

pub mod expert;
pub mod onnx;
pub mod onnx_check;

use crate::config::EnvConfig;
use crate::env::Env;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;

pub use expert::{Expert, ExpertPolicy};
pub use onnx::{OnnxPolicy, PolicyError, Selection};

/// Chooses actions for a batch of environments.
pub trait Policy: Send {
    /// Writes one action (0..=3) per environment into `actions`; `rngs[i]` is the random
    /// stream of the episode `envs[i]` runs. A pixel policy reads `env.observation()`; a
    /// privileged one (the expert) reads the world.
    fn act(&mut self, envs: &[&Env], rngs: &mut [ChaCha8Rng], actions: &mut Vec<u8>) -> Result<(), PolicyError>;
}

/// Uniformly random actions.
#[derive(Debug, Default, Clone, Copy)]
pub struct RandomPolicy;

impl Policy for RandomPolicy {
    fn act(&mut self, envs: &[&Env], rngs: &mut [ChaCha8Rng], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        actions.clear();
        actions.extend(rngs.iter_mut().take(envs.len()).map(|r| r.random_range(0..4u8)));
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

    /// What the policy is, for reports and recordings: `random` or the model's path, and
    /// the model file's sha256.
    pub fn identity(&self) -> Result<(String, Option<String>), PolicyError> {
        match self {
            PolicySpec::Random => Ok(("random".into(), None)),
            PolicySpec::Expert => Ok(("expert".into(), None)),
            PolicySpec::Onnx { path, .. } => {
                let bytes = crate::util::read_bounded(path, crate::limits::MAX_MODEL_BYTES).map_err(|e| PolicyError::Io { path: path.clone(), message: e.to_string() })?;
                Ok((path.display().to_string(), Some(crate::util::sha256_hex(&bytes))))
            }
        }
    }

    /// Loads the policy and checks it against the level before the first step
    /// (`level_name` None: against the config only, not the model's `bge.level`). Returns
    /// the policy and any warnings (a model without metadata).
    pub fn load(&self, config: &EnvConfig, level_name: Option<&str>) -> Result<(Box<dyn Policy>, Vec<String>), PolicyError> {
        match self {
            PolicySpec::Random => Ok((Box::new(RandomPolicy), Vec::new())),
            PolicySpec::Expert => Ok((Box::new(ExpertPolicy::default()), Vec::new())),
            PolicySpec::Onnx { path, selection } => {
                let p = OnnxPolicy::load(path, *selection)?;
                let warnings = p.check(config, level_name)?;
                Ok((Box::new(p), warnings))
            }
        }
    }
}
