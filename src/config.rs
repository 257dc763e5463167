//! The parameter table of SPEC §7, declared once in [`params!`]: the [`EnvConfig`] struct,
//! its defaults, the typed overrides ([`EnvConfig::set`]), the ranges and their validation,
//! the `key = value` pairs of reports, the Python config dict, the editor's rows and the
//! docs' table ([`params_markdown`]) all derive from that one declaration ([`PARAMS`]).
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

/// A parameter whose values are a fixed set of names (an enum of the table).
pub trait Named: Copy + Sized + 'static {
    /// Every variant, in the table's order.
    const ALL: &'static [Self];
    /// Each variant's name as written in a level or on the command line, in the order of `ALL`.
    const NAMES: &'static [&'static str];
    /// What a value of this kind is called in messages ("a reward function").
    const WHAT: &'static str;
    /// The position of `self` in [`Named::ALL`].
    fn position(self) -> usize;

    /// The name as written in a level or on the command line.
    fn name(self) -> &'static str {
        Self::NAMES[self.position()]
    }

    /// Parses a name as written in a level.
    fn from_name(s: &str) -> Option<Self> {
        Self::NAMES.iter().position(|n| *n == s).map(|i| Self::ALL[i])
    }
}

impl Named for RewardFunc {
    const ALL: &'static [Self] = &[RewardFunc::Sparse, RewardFunc::SparseStep, RewardFunc::ShapedNaive, RewardFunc::ShapedBudget, RewardFunc::ShapedComplex];
    const NAMES: &'static [&'static str] = &["sparse", "sparse_step", "shaped_naive", "shaped_budget", "shaped_complex"];
    const WHAT: &'static str = "reward function";
    fn position(self) -> usize {
        self as usize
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

impl Named for GripperControl {
    const ALL: &'static [Self] = &[GripperControl::Momentum, GripperControl::Direct];
    const NAMES: &'static [&'static str] = &["momentum", "direct"];
    const WHAT: &'static str = "control mode";
    fn position(self) -> usize {
        self as usize
    }
}

/// The most clutter items a level may ask for: more than this does not reliably fit
/// the spawn area of SPEC §2 with the 5 px gap.
pub const MAX_CLUTTER_ITEMS: u32 = 25;

/// The values one parameter takes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    /// `true` or `false`.
    Bool,
    /// An integer in `lo..=hi`; `over` says why a value above `hi` is refused (the range
    /// alone when `None`).
    Int { lo: u64, hi: u64, over: Option<&'static str> },
    /// A finite number above `lo` (or from `lo` when `lo_open` is false) up to `hi`, in `unit`.
    Float { lo: f32, lo_open: bool, hi: f32, unit: &'static str },
    /// One of these names.
    Choice(&'static [&'static str]),
}

impl Kind {
    /// The type's name in the docs' table.
    pub fn type_name(&self) -> &'static str {
        match self {
            Kind::Bool => "bool",
            Kind::Int { .. } => "int",
            Kind::Float { .. } => "float",
            Kind::Choice(_) => "enum",
        }
    }

    /// The range as a phrase, for messages, the editor and the docs.
    pub fn range(&self) -> String {
        match *self {
            Kind::Bool => "true or false".into(),
            Kind::Int { lo, hi: u64::MAX, .. } => format!("an integer ≥ {lo}"),
            Kind::Int { lo, hi, .. } => format!("{lo}..={hi}"),
            Kind::Float { lo, lo_open, hi, unit } => {
                let unit = if unit.is_empty() { String::new() } else { format!(" {unit}") };
                format!("{lo} {} x ≤ {hi}{unit}", if lo_open { "<" } else { "≤" })
            }
            Kind::Choice(names) => names.join(", "),
        }
    }
}

/// One row of the parameter table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Param {
    /// The key, as written in a level's `config`, an override or the Python dict.
    pub name: &'static str,
    /// Its values.
    pub kind: Kind,
    /// What it means, one line (the struct field's doc).
    pub doc: &'static str,
}

/// A type a parameter can have: how it reads an override's [`Value`], shows itself as
/// one, and checks itself against its row's [`Kind`].
pub trait ParamType: Sized {
    /// The typed value of an override, or what is wrong with it.
    fn from_value(key: &str, kind: &Kind, v: &Value) -> Result<Self, ConfigError>;
    /// The value, typed.
    fn to_value(&self) -> Value;
    /// Whether the value lies in its row's range.
    fn check(&self, key: &str, kind: &Kind) -> Result<(), ConfigError>;
}

fn out_of_range(key: &str, x: impl fmt::Display, kind: &Kind) -> ConfigError {
    ConfigError::new(key, format!("{x} is out of range ({})", kind.range()))
}

impl ParamType for bool {
    fn from_value(key: &str, _: &Kind, v: &Value) -> Result<Self, ConfigError> {
        match v {
            Value::Bool(b) => Ok(*b),
            other => Err(ConfigError::new(key, format!("expected true or false, found {other}"))),
        }
    }
    fn to_value(&self) -> Value {
        Value::Bool(*self)
    }
    fn check(&self, _: &str, _: &Kind) -> Result<(), ConfigError> {
        Ok(())
    }
}

macro_rules! unsigned_param {
    ($t:ty) => {
        impl ParamType for $t {
            fn from_value(key: &str, _: &Kind, v: &Value) -> Result<Self, ConfigError> {
                match v {
                    Value::Int(i) => <$t>::try_from(*i).map_err(|_| {
                        ConfigError::new(key, if *i < 0 { format!("must be a non-negative integer, found {i}") } else { format!("{i} is too large") })
                    }),
                    other => Err(ConfigError::new(key, format!("expected a non-negative integer, found {other}"))),
                }
            }
            fn to_value(&self) -> Value {
                Value::Int(*self as i128)
            }
            fn check(&self, key: &str, kind: &Kind) -> Result<(), ConfigError> {
                match *kind {
                    Kind::Int { lo, hi, over } => {
                        let x = *self as u64;
                        if x > hi
                            && let Some(why) = over
                        {
                            Err(ConfigError::new(key, format!("{x} {why} (at most {hi})")))
                        } else if x < lo || x > hi {
                            Err(out_of_range(key, x, kind))
                        } else {
                            Ok(())
                        }
                    }
                    _ => Ok(()),
                }
            }
        }
    };
}
unsigned_param!(u32);
unsigned_param!(u64);

impl ParamType for f32 {
    fn from_value(key: &str, _: &Kind, v: &Value) -> Result<Self, ConfigError> {
        match v {
            Value::Int(i) => Ok(*i as f32),
            Value::Float(x) => Ok(*x as f32),
            other => Err(ConfigError::new(key, format!("expected a number, found {other}"))),
        }
    }
    fn to_value(&self) -> Value {
        // The shortest decimal that reads back as this f32, so 4.91 shows (and reaches
        // Python) as 4.91 rather than 4.909999847.
        Value::Float(self.to_string().parse().unwrap_or(*self as f64))
    }
    fn check(&self, key: &str, kind: &Kind) -> Result<(), ConfigError> {
        match *kind {
            Kind::Float { lo, lo_open, hi, .. } => {
                let x = *self;
                let ok = x.is_finite() && (if lo_open { x > lo } else { x >= lo }) && x <= hi;
                if ok { Ok(()) } else { Err(out_of_range(key, x, kind)) }
            }
            _ => Ok(()),
        }
    }
}

impl<T: Named> ParamType for T {
    fn from_value(key: &str, _: &Kind, v: &Value) -> Result<Self, ConfigError> {
        let name = match v {
            Value::Str(s) => s.as_str(),
            other => return Err(ConfigError::new(key, format!("expected a {} name, found {other}", T::WHAT))),
        };
        T::from_name(name).ok_or_else(|| ConfigError::new(key, format!("unknown {} `{name}` (expected one of {})", T::WHAT, T::NAMES.join(", "))))
    }
    fn to_value(&self) -> Value {
        Value::Str(self.name().to_owned())
    }
    fn check(&self, _: &str, _: &Kind) -> Result<(), ConfigError> {
        Ok(())
    }
}

/// Declares the parameter table once: each row's doc, key, type, default and [`Kind`].
/// It makes [`EnvConfig`] (serde, `deny_unknown_fields`, every key defaulted), its
/// `Default`, [`PARAMS`], [`KEYS`] and the by-name access ([`EnvConfig::get`],
/// [`EnvConfig::set`], [`EnvConfig::validate`]).
macro_rules! params {
    ($( $(#[doc = $doc:literal])+ $name:ident : $ty:ty = $default:expr, $kind:expr; )+) => {
        /// The environment's parameters (SPEC §7). Field names are the keys of a level's
        /// `config`; the table is [`PARAMS`].
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct EnvConfig {
            $( $(#[doc = $doc])+ pub $name: $ty, )+
        }

        impl Default for EnvConfig {
            fn default() -> Self {
                Self { $( $name: $default, )+ }
            }
        }

        /// The parameter table, in the order of SPEC §7.
        pub const PARAMS: &[Param] = &[ $( Param { name: stringify!($name), kind: $kind, doc: concat!($($doc),+) }, )+ ];

        /// The keys of [`EnvConfig`], in the order of SPEC §7.
        pub const KEYS: &[&str] = &[ $( stringify!($name), )+ ];

        impl EnvConfig {
            /// One key's value, typed; `None` for an unknown key.
            pub fn get(&self, key: &str) -> Option<Value> {
                match key {
                    $( stringify!($name) => Some(ParamType::to_value(&self.$name)), )+
                    _ => None,
                }
            }

            /// Sets one key from a typed value; then the caller validates the whole config.
            pub fn set(&mut self, key: &str, value: &Value) -> Result<(), ConfigError> {
                match key {
                    $( stringify!($name) => { self.$name = <$ty as ParamType>::from_value(key, &$kind, value)?; Ok(()) } )+
                    _ => Err(ConfigError::new(key, format!("unknown key (the keys are: {})", KEYS.join(", ")))),
                }
            }

            /// Checks every key against its range (SPEC §7). The first problem found is returned.
            pub fn validate(&self) -> Result<(), ConfigError> {
                $( ParamType::check(&self.$name, stringify!($name), &$kind)?; )+
                Ok(())
            }
        }
    };
}

params! {
    /// Seeds every random draw.
    seed: u64 = 0, Kind::Int { lo: 0, hi: u64::MAX, over: None };
    /// Gray (one channel) observation frames instead of RGB.
    grayscale: bool = true, Kind::Bool;
    /// Agent-centric view (true) or the fixed world frame (false).
    transpose: bool = true, Kind::Bool;
    /// Still physics frames at reset.
    noops: u32 = 50, Kind::Int { lo: 0, hi: 10_000, over: None };
    /// A new layout each episode.
    randomise: bool = true, Kind::Bool;
    /// Full domain randomisation (SPEC §6).
    randomise_domain: bool = false, Kind::Bool;
    /// Stacked frames in an observation.
    agent_history_len: u32 = 4, Kind::Int { lo: 1, hi: 16, over: None };
    /// Physics frames per agent step.
    agent_act_repeat: u32 = 4, Kind::Int { lo: 1, hi: 100, over: None };
    /// Gripper speed.
    agent_speed: f32 = 300.0, Kind::Float { lo: 0.0, lo_open: true, hi: 5000.0, unit: "px/s" };
    /// Gripper turn rate.
    agent_ang_speed: f32 = 4.91, Kind::Float { lo: 0.0, lo_open: true, hi: 100.0, unit: "rad/s" };
    /// Clutter count.
    clutter_items: u32 = 10, Kind::Int { lo: 0, hi: MAX_CLUTTER_ITEMS as u64, over: Some("is more clutter than fits the table") };
    /// Mass of the goal object and of each clutter item.
    clutter_mass: f32 = 1.0, Kind::Float { lo: 0.0, lo_open: true, hi: 1000.0, unit: "" };
    /// The reward function (SPEC §5).
    reward_func: RewardFunc = RewardFunc::ShapedBudget, Kind::Choice(RewardFunc::NAMES);
    /// Agent steps before truncation.
    max_timesteps: u32 = 300, Kind::Int { lo: 1, hi: 1_000_000, over: None };
    /// Ground friction coefficient.
    friction_coeff: f32 = 0.2, Kind::Float { lo: 0.0, lo_open: false, hi: 10.0, unit: "" };
    /// How actions drive the gripper (SPEC §3).
    gripper_control: GripperControl = GripperControl::Momentum, Kind::Choice(GripperControl::NAMES);
}

impl Param {
    /// The meaning, without the doc comment's leading space.
    pub fn meaning(&self) -> &'static str {
        self.doc.trim()
    }
}

/// The parameter table as Markdown (key, type, default, range, meaning), as docs/spec.md §7
/// shows it (a test keeps the two equal).
pub fn params_markdown() -> String {
    let d = EnvConfig::default();
    let mut s = String::from("| key | type | default | range | meaning |\n|---|---|---|---|---|\n");
    for p in PARAMS {
        let default = d.get(p.name).map(|v| v.to_string()).unwrap_or_default();
        s.push_str(&format!("| {} | {} | {} | {} | {} |\n", p.name, p.kind.type_name(), default, p.kind.range(), p.meaning()));
    }
    s
}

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
    /// An integer (wide enough for every u64 seed and a negative count alike).
    Int(i128),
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
        if let Ok(i) = t.parse::<i128>() {
            return Value::Int(i);
        }
        if let Ok(x) = t.parse::<f64>() {
            return Value::Float(x);
        }
        Value::Str(t.trim_matches('"').to_owned())
    }
}

impl EnvConfig {
    /// Agent decisions per second of simulated time (a decision holds for
    /// `agent_act_repeat` physics frames of `DT`).
    pub fn decisions_per_second(&self) -> f32 {
        1.0 / (crate::DT * self.agent_act_repeat.max(1) as f32)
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
        PARAMS.iter().map(|p| (p.name, self.get(p.name).map(|v| v.to_string()).unwrap_or_default())).collect()
    }

    /// The config as typed `key, value` pairs in the order of SPEC §7 (for the Python dict).
    pub fn values(&self) -> Vec<(&'static str, Value)> {
        PARAMS.iter().filter_map(|p| Some((p.name, self.get(p.name)?))).collect()
    }
}

/// Parses a `key=value` override as given on the command line.
pub fn parse_override(text: &str) -> Result<(String, Value), ConfigError> {
    let (k, v) = text.split_once('=').ok_or_else(|| ConfigError::new(text, "an override is written key=value"))?;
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
        let keys: Vec<&str> = c.pairs().iter().map(|(k, _)| *k).collect();
        assert_eq!(keys, KEYS);
        assert_eq!(c.get("agent_ang_speed"), Some(Value::Float(4.91)));
    }

    #[test]
    fn the_docs_table_is_the_declared_table() {
        let spec = include_str!("../docs/spec.md");
        let table = params_markdown();
        assert!(spec.contains(&table), "docs/spec.md §7 differs from the declared table; it should read:\n{table}");
    }

    #[test]
    fn every_key_round_trips_and_its_kind_decides_what_it_accepts() {
        let d = EnvConfig::default();
        let mut c = d.clone();
        for p in PARAMS {
            c.set(p.name, &d.get(p.name).unwrap()).unwrap();
        }
        assert_eq!(c, d);
        for p in PARAMS {
            let mut c = d.clone();
            match p.kind {
                Kind::Bool => {
                    c.set(p.name, &Value::Bool(false)).unwrap();
                    assert_eq!(c.get(p.name), Some(Value::Bool(false)));
                    assert!(c.set(p.name, &Value::Int(3)).is_err(), "{}", p.name);
                }
                Kind::Choice(names) => {
                    for n in names {
                        c.set(p.name, &Value::Str(n.to_string())).unwrap();
                        assert_eq!(c.get(p.name), Some(Value::Str(n.to_string())));
                    }
                    let e = c.set(p.name, &Value::Str("nope".into())).unwrap_err();
                    assert!(e.problem.contains(names[0]), "{e}");
                }
                Kind::Int { lo, hi, .. } => {
                    for ok in [lo, hi] {
                        c.set(p.name, &Value::Int(ok as i128)).unwrap();
                        c.validate().unwrap();
                    }
                    if hi < u64::MAX {
                        c.set(p.name, &Value::Int(hi as i128 + 1)).unwrap();
                        assert_eq!(c.validate().unwrap_err().key, p.name);
                    }
                    assert!(c.set(p.name, &Value::Int(-1)).is_err(), "{}", p.name);
                    assert!(c.set(p.name, &Value::Float(1.5)).is_err(), "{}", p.name);
                }
                Kind::Float { lo, lo_open, hi, .. } => {
                    c.set(p.name, &Value::Float(hi as f64)).unwrap();
                    c.validate().unwrap();
                    c.set(p.name, &Value::Float(lo as f64)).unwrap();
                    assert_eq!(c.validate().is_err(), lo_open, "{}", p.name);
                    for bad in [f64::NAN, f64::INFINITY, hi as f64 * 2.0 + 1.0] {
                        c.set(p.name, &Value::Float(bad)).unwrap();
                        assert_eq!(c.validate().unwrap_err().key, p.name);
                    }
                }
            }
        }
    }

    #[test]
    fn the_largest_seed_is_a_seed() {
        let mut c = EnvConfig::default();
        let (k, v) = parse_override(&format!("seed={}", u64::MAX)).unwrap();
        c.set(&k, &v).unwrap();
        assert_eq!(c.seed, u64::MAX);
        assert_eq!(c.get("seed"), Some(Value::Int(u64::MAX as i128)));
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
