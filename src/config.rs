//! The parameter table of SPEC §7: [`EnvConfig`], its defaults and its validation.
//!
//! Every key keeps the name the environment's users already know. A value out of its
//! sensible range is rejected with a [`ConfigError`] naming the key; nothing is clamped.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The reward function of SPEC §5.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardFunc {
    /// 0 per step; +1 success, −1 failure.
    Sparse,
    /// −1 per step; +1 success, −1 failure.
    SparseStep,
    /// +2 / +1 / −1 by how many of the two distances fell; ±100 at the end.
    ShapedNaive,
    /// Progress on the best total distance, scaled to 100 over the episode; ±100 at the end.
    ShapedBudget,
    /// The clipped, time- and idleness-penalised shaping of the thesis; ±100 at the end.
    ShapedComplex,
}

impl RewardFunc {
    /// All variants, in the order of SPEC §5.
    pub const ALL: [RewardFunc; 5] = [
        RewardFunc::Sparse,
        RewardFunc::SparseStep,
        RewardFunc::ShapedNaive,
        RewardFunc::ShapedBudget,
        RewardFunc::ShapedComplex,
    ];

    /// The key's value as written in a level or on the command line.
    pub fn name(self) -> &'static str {
        match self {
            RewardFunc::Sparse => "sparse",
            RewardFunc::SparseStep => "sparse_step",
            RewardFunc::ShapedNaive => "shaped_naive",
            RewardFunc::ShapedBudget => "shaped_budget",
            RewardFunc::ShapedComplex => "shaped_complex",
        }
    }

    /// Parses a name as written in a level.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == s)
    }
}

/// How an action drives the gripper (SPEC §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperControl {
    /// An action sets one velocity component; the other keeps its last value.
    Momentum,
    /// An action sets both components, the one it does not name to zero.
    Direct,
}

impl GripperControl {
    /// Every mode.
    pub const ALL: [GripperControl; 2] = [GripperControl::Momentum, GripperControl::Direct];

    /// The key's value as written in a level or on the command line.
    pub fn name(self) -> &'static str {
        match self {
            GripperControl::Momentum => "momentum",
            GripperControl::Direct => "direct",
        }
    }
    /// Parses a name as written in a level.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "momentum" => Some(Self::Momentum),
            "direct" => Some(Self::Direct),
            _ => None,
        }
    }
}

/// The most clutter items a level may ask for: more than this does not reliably fit
/// the spawn area of SPEC §2 with the 5 px gap.
pub const MAX_CLUTTER_ITEMS: u32 = 25;

/// The environment's parameters (SPEC §7). Field names are the keys of a level's `config`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Seeds every random draw.
    pub seed: u64,
    /// Gray (one channel) observation frames instead of RGB.
    pub grayscale: bool,
    /// Agent-centric view (true) or the fixed world frame (false).
    pub transpose: bool,
    /// Still physics frames at reset.
    pub noops: u32,
    /// Random spawns each episode.
    pub randomise: bool,
    /// Full domain randomisation (SPEC §6).
    pub randomise_domain: bool,
    /// Stacked frames in an observation.
    pub agent_history_len: u32,
    /// Physics frames per agent step.
    pub agent_act_repeat: u32,
    /// Gripper speed, px/s.
    pub agent_speed: f32,
    /// Gripper turn rate, rad/s.
    pub agent_ang_speed: f32,
    /// Clutter count.
    pub clutter_items: u32,
    /// Mass of every clutter item and of the goal object.
    pub clutter_mass: f32,
    /// The reward function.
    pub reward_func: RewardFunc,
    /// Agent steps before truncation.
    pub max_timesteps: u32,
    /// Ground friction coefficient.
    pub friction_coeff: f32,
    /// How actions drive the gripper.
    pub gripper_control: GripperControl,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            grayscale: true,
            transpose: true,
            noops: 50,
            randomise: true,
            randomise_domain: false,
            agent_history_len: 4,
            agent_act_repeat: 4,
            agent_speed: 300.0,
            agent_ang_speed: 4.91,
            clutter_items: 10,
            clutter_mass: 1.0,
            reward_func: RewardFunc::ShapedBudget,
            max_timesteps: 300,
            friction_coeff: 0.2,
            gripper_control: GripperControl::Momentum,
        }
    }
}

/// The keys of [`EnvConfig`], in the order of SPEC §7.
pub const KEYS: [&str; 16] = [
    "seed",
    "grayscale",
    "transpose",
    "noops",
    "randomise",
    "randomise_domain",
    "agent_history_len",
    "agent_act_repeat",
    "agent_speed",
    "agent_ang_speed",
    "clutter_items",
    "clutter_mass",
    "reward_func",
    "max_timesteps",
    "friction_coeff",
    "gripper_control",
];

/// A parameter that is out of range, of the wrong type, or unknown.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{key}`: {problem}")]
pub struct ConfigError {
    /// The key's name.
    pub key: String,
    /// What is wrong with it.
    pub problem: String,
}

impl ConfigError {
    pub(crate) fn new(key: &str, problem: impl fmt::Display) -> Self {
        Self { key: key.to_owned(), problem: problem.to_string() }
    }
}

/// A typed value for one key, as given by an override (`key=value`).
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// `true` / `false`.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A number with a fraction.
    Float(f64),
    /// A name (`sparse`, `momentum`, …).
    Str(String),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Bool(b) => write!(f, "{b}"),
            Value::Int(i) => write!(f, "{i}"),
            Value::Float(x) => write!(f, "{x}"),
            Value::Str(s) => write!(f, "{s}"),
        }
    }
}

impl Value {
    /// Parses the text of a command-line override: `true`, `12`, `0.5`, `sparse`.
    pub fn parse(text: &str) -> Value {
        let t = text.trim();
        match t {
            "true" => return Value::Bool(true),
            "false" => return Value::Bool(false),
            _ => {}
        }
        if let Ok(i) = t.parse::<i64>() {
            return Value::Int(i);
        }
        if let Ok(x) = t.parse::<f64>() {
            return Value::Float(x);
        }
        Value::Str(t.trim_matches('"').to_owned())
    }
}

fn want_bool(key: &str, v: &Value) -> Result<bool, ConfigError> {
    match v {
        Value::Bool(b) => Ok(*b),
        other => Err(ConfigError::new(key, format!("expected true or false, found {other}"))),
    }
}

fn want_u32(key: &str, v: &Value) -> Result<u32, ConfigError> {
    match v {
        Value::Int(i) if *i >= 0 && *i <= u32::MAX as i64 => Ok(*i as u32),
        Value::Int(i) => Err(ConfigError::new(key, format!("must be a non-negative integer, found {i}"))),
        other => Err(ConfigError::new(key, format!("expected an integer, found {other}"))),
    }
}

fn want_f32(key: &str, v: &Value) -> Result<f32, ConfigError> {
    match v {
        Value::Int(i) => Ok(*i as f32),
        Value::Float(x) => Ok(*x as f32),
        other => Err(ConfigError::new(key, format!("expected a number, found {other}"))),
    }
}

impl EnvConfig {
    /// Sets one key from a typed value, then the caller validates the whole config.
    pub fn set(&mut self, key: &str, value: &Value) -> Result<(), ConfigError> {
        match key {
            "seed" => match value {
                Value::Int(i) if *i >= 0 => self.seed = *i as u64,
                other => return Err(ConfigError::new(key, format!("must be a non-negative integer, found {other}"))),
            },
            "grayscale" => self.grayscale = want_bool(key, value)?,
            "transpose" => self.transpose = want_bool(key, value)?,
            "noops" => self.noops = want_u32(key, value)?,
            "randomise" => self.randomise = want_bool(key, value)?,
            "randomise_domain" => self.randomise_domain = want_bool(key, value)?,
            "agent_history_len" => self.agent_history_len = want_u32(key, value)?,
            "agent_act_repeat" => self.agent_act_repeat = want_u32(key, value)?,
            "agent_speed" => self.agent_speed = want_f32(key, value)?,
            "agent_ang_speed" => self.agent_ang_speed = want_f32(key, value)?,
            "clutter_items" => self.clutter_items = want_u32(key, value)?,
            "clutter_mass" => self.clutter_mass = want_f32(key, value)?,
            "max_timesteps" => self.max_timesteps = want_u32(key, value)?,
            "friction_coeff" => self.friction_coeff = want_f32(key, value)?,
            "reward_func" => {
                let name = match value {
                    Value::Str(s) => s.as_str(),
                    other => return Err(ConfigError::new(key, format!("expected a reward function name, found {other}"))),
                };
                self.reward_func = RewardFunc::from_name(name).ok_or_else(|| {
                    let all: Vec<_> = RewardFunc::ALL.iter().map(|r| r.name()).collect();
                    ConfigError::new(key, format!("unknown reward function `{name}` (expected one of {})", all.join(", ")))
                })?;
            }
            "gripper_control" => {
                let name = match value {
                    Value::Str(s) => s.as_str(),
                    other => return Err(ConfigError::new(key, format!("expected momentum or direct, found {other}"))),
                };
                self.gripper_control = GripperControl::from_name(name).ok_or_else(|| {
                    ConfigError::new(key, format!("unknown control mode `{name}` (expected momentum or direct)"))
                })?;
            }
            _ => {
                return Err(ConfigError::new(key, format!("unknown key (the keys are: {})", KEYS.join(", "))));
            }
        }
        Ok(())
    }

    /// The range each key must lie in, as a human-readable phrase (for messages and the editor).
    pub fn range_of(key: &str) -> &'static str {
        match key {
            "noops" => "0..=10000",
            "agent_history_len" => "1..=16",
            "agent_act_repeat" => "1..=100",
            "agent_speed" => "finite, 0 < v <= 5000 px/s",
            "agent_ang_speed" => "finite, 0 < w <= 100 rad/s",
            "clutter_items" => "0..=25",
            "clutter_mass" => "finite, 0 < m <= 1000",
            "max_timesteps" => "1..=1000000",
            "friction_coeff" => "finite, 0 <= mu <= 10",
            _ => "any",
        }
    }

    /// Checks every key against its range (SPEC §7). The first problem found is returned.
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn finite_in(key: &str, x: f32, lo_excl: bool, lo: f32, hi: f32) -> Result<(), ConfigError> {
            let ok = x.is_finite() && (if lo_excl { x > lo } else { x >= lo }) && x <= hi;
            if ok {
                Ok(())
            } else {
                Err(ConfigError::new(key, format!("{x} is out of range ({})", EnvConfig::range_of(key))))
            }
        }
        fn int_in(key: &str, x: u32, lo: u32, hi: u32) -> Result<(), ConfigError> {
            if (lo..=hi).contains(&x) {
                Ok(())
            } else {
                Err(ConfigError::new(key, format!("{x} is out of range ({})", EnvConfig::range_of(key))))
            }
        }
        int_in("noops", self.noops, 0, 10_000)?;
        int_in("agent_history_len", self.agent_history_len, 1, 16)?;
        int_in("agent_act_repeat", self.agent_act_repeat, 1, 100)?;
        finite_in("agent_speed", self.agent_speed, true, 0.0, 5000.0)?;
        finite_in("agent_ang_speed", self.agent_ang_speed, true, 0.0, 100.0)?;
        if self.clutter_items > MAX_CLUTTER_ITEMS {
            return Err(ConfigError::new(
                "clutter_items",
                format!("{} is more clutter than fits the table (at most {MAX_CLUTTER_ITEMS})", self.clutter_items),
            ));
        }
        finite_in("clutter_mass", self.clutter_mass, true, 0.0, 1000.0)?;
        int_in("max_timesteps", self.max_timesteps, 1, 1_000_000)?;
        finite_in("friction_coeff", self.friction_coeff, false, 0.0, 10.0)?;
        Ok(())
    }

    /// Agent decisions per second of simulated time (a decision holds for
    /// `agent_act_repeat` physics frames of `DT`).
    pub fn decisions_per_second(&self) -> f32 {
        1.0 / (crate::sim::DT * self.agent_act_repeat.max(1) as f32)
    }

    /// Channels of one observation frame: 1 (gray) or 3 (RGB).
    pub fn frame_channels(&self) -> usize {
        if self.grayscale { 1 } else { 3 }
    }

    /// Channels of a stacked observation: `agent_history_len × frame_channels`.
    pub fn obs_channels(&self) -> usize {
        self.agent_history_len as usize * self.frame_channels()
    }

    /// The config as `key = value` pairs in the order of SPEC §7 (for reports and records).
    pub fn pairs(&self) -> Vec<(&'static str, String)> {
        vec![
            ("seed", self.seed.to_string()),
            ("grayscale", self.grayscale.to_string()),
            ("transpose", self.transpose.to_string()),
            ("noops", self.noops.to_string()),
            ("randomise", self.randomise.to_string()),
            ("randomise_domain", self.randomise_domain.to_string()),
            ("agent_history_len", self.agent_history_len.to_string()),
            ("agent_act_repeat", self.agent_act_repeat.to_string()),
            ("agent_speed", self.agent_speed.to_string()),
            ("agent_ang_speed", self.agent_ang_speed.to_string()),
            ("clutter_items", self.clutter_items.to_string()),
            ("clutter_mass", self.clutter_mass.to_string()),
            ("reward_func", self.reward_func.name().to_owned()),
            ("max_timesteps", self.max_timesteps.to_string()),
            ("friction_coeff", self.friction_coeff.to_string()),
            ("gripper_control", self.gripper_control.name().to_owned()),
        ]
    }
}

/// Parses a `key=value` override as given on the command line.
pub fn parse_override(text: &str) -> Result<(String, Value), ConfigError> {
    let (k, v) = text
        .split_once('=')
        .ok_or_else(|| ConfigError::new(text, "an override is written key=value"))?;
    Ok((k.trim().to_owned(), Value::parse(v)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_spec() {
        let c = EnvConfig::default();
        c.validate().unwrap();
        assert_eq!(c.obs_channels(), 4);
        assert_eq!(c.reward_func, RewardFunc::ShapedBudget);
        assert_eq!(c.pairs().len(), KEYS.len());
        for ((k, _), key) in c.pairs().iter().zip(KEYS) {
            assert_eq!(*k, key);
        }
    }

    #[test]
    fn out_of_range_names_the_key() {
        let c = EnvConfig { agent_act_repeat: 0, ..EnvConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "agent_act_repeat");
        let c = EnvConfig { agent_speed: f32::NAN, ..EnvConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "agent_speed");
        let c = EnvConfig { clutter_items: 400, ..EnvConfig::default() };
        let e = c.validate().unwrap_err();
        assert!(e.to_string().contains("more clutter than fits"), "{e}");
    }

    #[test]
    fn overrides_parse_and_type_check() {
        let mut c = EnvConfig::default();
        let (k, v) = parse_override("reward_func=sparse").unwrap();
        c.set(&k, &v).unwrap();
        assert_eq!(c.reward_func, RewardFunc::Sparse);
        let (k, v) = parse_override("noops=-3").unwrap();
        assert!(c.set(&k, &v).unwrap_err().problem.contains("non-negative"));
        let (k, v) = parse_override("grayscale=3").unwrap();
        assert!(c.set(&k, &v).is_err());
        assert!(c.set("no_such_key", &Value::Int(1)).unwrap_err().problem.contains("unknown key"));
        assert!(parse_override("novalue").is_err());
    }
}
