//! ONNX policies through `ort`, on a real ONNX Runtime loaded at run time from
//! `ORT_DYLIB_PATH` (a `libonnxruntime.so`), or on the pure-Rust tract backend in a build with
//! the `tract` feature ([`backend`]). One code path serves both: the backend only decides
//! which `OrtApi` `ort` is handed.
//!
//! The model contract is written down in `models/README.md`: one input
//! `[batch, C, 84, 84]` (uint8 or float32 holding raw 0–255 values), outputs recognised by
//! name (`logits`, `q_values` or `actions`), and `bge.*` metadata properties ([`meta`])
//! checked against the level before the first step. The action is chosen from the outputs
//! by [`super::select`].

pub mod backend;
pub mod meta;

pub use super::select::{Selection, argmax, sample_softmax};
use backend::environment;
pub use backend::{BackendInfo, backend};
pub(crate) use meta::meta_of;
pub use meta::{ModelMeta, ObsMeta, read_meta};

use crate::config::EnvConfig;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Something wrong with a model file, or with running it.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PolicyError {
    /// The file could not be read.
    #[error("{path}: cannot read the model: {error}")]
    Io {
        /// The model.
        path: PathBuf,
        /// The cause (shared, so that the error stays `Clone`).
        #[source]
        error: Arc<std::io::Error>,
    },
    /// Not an ONNX model (or a truncated one).
    #[error("{path}: not a valid ONNX model ({message})")]
    NotOnnx {
        /// The model.
        path: PathBuf,
        /// What is wrong (with the decoder's words, when it refused).
        message: String,
        /// The protobuf decoder's error, when it refused the bytes.
        #[source]
        cause: Option<Arc<prost::DecodeError>>,
    },
    /// The model is outside what a policy network needs (checked before the backend
    /// sees it: see [`super::onnx_check`]).
    #[error("{path}: refused before loading: {problem}")]
    Refused {
        /// The model.
        path: PathBuf,
        /// What is outside the contract.
        problem: String,
    },
    /// The inference backend refused the model or failed to run it.
    #[error("{path}: {backend}: {error}")]
    Backend {
        /// The model.
        path: PathBuf,
        /// tract or onnxruntime.
        backend: String,
        /// What it said (shared, so that the error stays `Clone`).
        #[source]
        error: Arc<ort::Error>,
    },
    /// The backend itself could not be set up (e.g. a bad `ORT_DYLIB_PATH`).
    #[error("cannot set up the inference backend: {0}")]
    BackendSetup(String),
    /// The input is not `[batch, C, 84, 84]` of uint8 or float32.
    #[error("{path}: input `{name}`: expected {expected}, found {found}")]
    InputShape {
        /// The model.
        path: PathBuf,
        /// The input tensor's name.
        name: String,
        /// What the contract asks.
        expected: String,
        /// What the model has.
        found: String,
    },
    /// No output named `logits`, `q_values` or `actions`.
    #[error("{path}: no recognised output: expected one named `logits` [batch, 4], `q_values` [batch, 4] or `actions` [batch]; the model has {found}")]
    MissingOutput {
        /// The model.
        path: PathBuf,
        /// The outputs it has.
        found: String,
    },
    /// The model's metadata (or shape) disagrees with the level.
    #[error("{path}: the model does not fit the level: {what}: the model says {model}, the level says {level}")]
    Mismatch {
        /// The model.
        path: PathBuf,
        /// Which property.
        what: String,
        /// The model's side.
        model: String,
        /// The level's side.
        level: String,
    },
    /// The model's `bge.*` metadata is ambiguous or names what BGE does not know.
    #[error("{path}: metadata `{key}`: {problem}")]
    Metadata {
        /// The model.
        path: PathBuf,
        /// The key (escaped for printing).
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// The model produced something outside the contract at run time.
    #[error("{path}: output `{name}`: {problem}")]
    BadOutput {
        /// The model.
        path: PathBuf,
        /// The output.
        name: String,
        /// What is wrong.
        problem: String,
    },
}

impl PolicyError {
    /// Whether the model is sound but made for another level's contract (its frame stack or
    /// channels, or its metadata's level parameters): `bge suite` reports such a cell as not
    /// fitting. Every other error (an unreadable or refused model, no backend) is the run's.
    pub fn is_contract_mismatch(&self) -> bool {
        matches!(self, PolicyError::InputShape { .. } | PolicyError::Mismatch { .. })
    }
}

/// What the model's recognised output is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputKind {
    /// Actor logits `[batch, 4]`.
    Logits,
    /// Q-values `[batch, 4]`.
    QValues,
    /// Chosen actions `[batch]`, int64.
    Actions,
}

impl OutputKind {
    fn name(self) -> &'static str {
        match self {
            OutputKind::Logits => "logits",
            OutputKind::QValues => "q_values",
            OutputKind::Actions => "actions",
        }
    }
}

enum InputBuf {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

/// A loaded ONNX policy.
pub struct OnnxPolicy {
    path: PathBuf,
    session: Session,
    backend: String,
    input_name: String,
    input: InputBuf,
    channels: usize,
    output: OutputKind,
    selection: Selection,
    /// The model's metadata.
    pub meta: ModelMeta,
    /// sha256 of the model file.
    pub sha256: String,
}

fn describe(v: &ValueType) -> String {
    match v {
        ValueType::Tensor { ty, shape, .. } => {
            let dims: Vec<String> = shape.iter().map(|d| if *d < 0 { "batch?".into() } else { d.to_string() }).collect();
            format!("{ty:?} [{}]", dims.join(", "))
        }
        other => format!("{other:?}"),
    }
}

/// A model file's bytes, read within the size bound.
pub fn read_model(path: &Path) -> Result<Vec<u8>, PolicyError> {
    crate::util::read_bounded(path, crate::limits::MAX_MODEL_BYTES).map_err(|e| PolicyError::Io { path: path.to_owned(), error: Arc::new(e) })
}

impl OnnxPolicy {
    /// Loads a model and checks its input and outputs against the contract.
    pub fn load(path: &Path, selection: Selection) -> Result<OnnxPolicy, PolicyError> {
        let bytes = read_model(path)?;
        let sha256 = crate::util::sha256_hex(&bytes);
        OnnxPolicy::from_bytes(path, &bytes, sha256, selection)
    }

    /// A session over a model already read and hashed (`path` names it in messages),
    /// checked against the contract.
    pub fn from_bytes(path: &Path, bytes: &[u8], sha256: String, selection: Selection) -> Result<OnnxPolicy, PolicyError> {
        // One decode of the protobuf serves the metadata and the pre-backend check.
        let model = crate::policy::onnx_check::decode(path, bytes)?;
        let meta = meta_of(path, &model)?;
        crate::policy::onnx_check::check_model(path, &model)?;
        let backend = backend()?.name.clone();
        let be = |e: ort::Error| PolicyError::Backend { path: path.to_owned(), backend: backend.clone(), error: Arc::new(e) };
        let session = Session::builder(environment()?)
            .map_err(be)?
            .with_intra_threads(1)
            .map_err(|e| be(e.into()))?
            .with_inter_threads(1)
            .map_err(|e| be(e.into()))?
            .commit_from_memory(bytes)
            .map_err(be)?;
        let inputs = session.inputs();
        let expected = "one tensor of uint8 or float32 shaped [batch, C, 84, 84]".to_owned();
        if inputs.len() != 1 {
            let names: Vec<_> = inputs.iter().map(|i| format!("`{}`", i.name())).collect();
            return Err(PolicyError::InputShape { path: path.to_owned(), name: names.join(", "), expected, found: format!("{} inputs", inputs.len()) });
        }
        let input = &inputs[0];
        let input_name = input.name().to_owned();
        let bad = |found: String| PolicyError::InputShape { path: path.to_owned(), name: input_name.clone(), expected: expected.clone(), found };
        let (ty, shape) = match input.dtype() {
            ValueType::Tensor { ty, shape, .. } => (*ty, shape.to_vec()),
            other => return Err(bad(format!("{other:?}"))),
        };
        let fits = shape.len() == 4 && shape[1] > 0 && shape[2] == 84 && shape[3] == 84 && matches!(ty, TensorElementType::Uint8 | TensorElementType::Float32);
        if !fits {
            return Err(bad(describe(input.dtype())));
        }
        let channels = shape[1] as usize;
        let outputs = session.outputs();
        let find = |n: &str| outputs.iter().find(|o| o.name() == n);
        let output = if find("logits").is_some() {
            OutputKind::Logits
        } else if find("q_values").is_some() {
            OutputKind::QValues
        } else if find("actions").is_some() {
            OutputKind::Actions
        } else {
            let found: Vec<_> = outputs.iter().map(|o| format!("`{}` {}", o.name(), describe(o.dtype()))).collect();
            return Err(PolicyError::MissingOutput { path: path.to_owned(), found: if found.is_empty() { "no outputs".into() } else { found.join(", ") } });
        };
        let input = if ty == TensorElementType::Uint8 { InputBuf::U8(Vec::new()) } else { InputBuf::F32(Vec::new()) };
        Ok(OnnxPolicy { path: path.to_owned(), session, backend, input_name, input, channels, output, selection, meta, sha256 })
    }

    /// Channels the model reads.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Which recognised output the model has.
    pub fn output_kind(&self) -> OutputKind {
        self.output
    }

    /// Checks the model against the level before the first step. A model without `bge.*`
    /// metadata is accepted when its input shape fits, with a warning. `level_name` None
    /// skips the `bge.level` check.
    pub fn check(&self, config: &EnvConfig, level_name: Option<&str>) -> Result<Vec<String>, PolicyError> {
        let mismatch = |what: &str, model: String, level: String| PolicyError::Mismatch { path: self.path.clone(), what: what.into(), model, level };
        let want = config.obs_channels();
        if self.channels != want {
            return Err(mismatch(
                "observation channels",
                format!("{} input channels", self.channels),
                format!("{want} ({} frames × {} channel{})", config.agent_history_len, config.frame_channels(), if config.grayscale { "" } else { "s" }),
            ));
        }
        // The recognised output's declared shape: BGE's action space is 0..=3 on every level.
        if let Some(o) = self.session.outputs().iter().find(|o| o.name() == self.output.name())
            && let ValueType::Tensor { shape, .. } = o.dtype()
        {
            let fits = match self.output {
                OutputKind::Logits | OutputKind::QValues => shape.len() == 2 && (shape[1] == 4 || shape[1] < 0),
                OutputKind::Actions => shape.len() == 1,
            };
            if !fits {
                let want = if self.output == OutputKind::Actions { "[batch]" } else { "[batch, 4]" };
                return Err(mismatch(
                    &format!("output `{}` shape", self.output.name()),
                    format!("declared {}", describe(o.dtype())),
                    format!("{want}: the level has 4 actions (0..=3)"),
                ));
            }
        }
        let mut warnings = Vec::new();
        if let Some(o) = &self.meta.obs {
            if o.history_len != config.agent_history_len {
                return Err(mismatch("agent_history_len", o.history_len.to_string(), config.agent_history_len.to_string()));
            }
            if o.grayscale != config.grayscale {
                return Err(mismatch("grayscale", o.grayscale.to_string(), config.grayscale.to_string()));
            }
            if o.transpose != config.transpose {
                return Err(mismatch("transpose", o.transpose.to_string(), config.transpose.to_string()));
            }
            if o.act_repeat != config.agent_act_repeat {
                return Err(mismatch("agent_act_repeat", o.act_repeat.to_string(), config.agent_act_repeat.to_string()));
            }
        } else {
            warnings.push(format!(
                "{}: the model has no bge.obs metadata; accepted because its input [batch, {}, 84, 84] fits the level",
                self.path.display(),
                self.channels
            ));
        }
        if let Some(algo) = &self.meta.algo {
            let ok = match algo.as_str() {
                "ppo" | "a2c" => self.output == OutputKind::Logits,
                "dqn" => self.output == OutputKind::QValues,
                _ => true,
            };
            if !ok {
                return Err(mismatch("bge.algo vs outputs", format!("{algo} with a `{}` output", self.output.name()), "—".into()));
            }
        }
        if let (Some(l), Some(want)) = (&self.meta.level, level_name)
            && l != want
        {
            return Err(mismatch(
                "bge.level (pass --any-level to evaluate it on another level)",
                crate::util::printable(l).into_owned(),
                crate::util::printable(want).into_owned(),
            ));
        }
        Ok(warnings)
    }

    /// Runs the model once on a blank observation and checks its recognised output against
    /// the contract (shape, finite values, actions in range): what the first step of an
    /// evaluation would find, found before it (`bge model info --level`).
    pub fn probe(&mut self) -> Result<(), PolicyError> {
        let blank = vec![0u8; self.channels * 84 * 84];
        self.infer(&[&blank]).map(|_| ())
    }

    /// Runs the model on a batch and returns the named outputs (float32, or int64 converted
    /// to f64-exact f32 for actions) with their shapes; `None` for a name the run lacks.
    pub fn run_named(&mut self, obs: &[&[u8]], names: &[&str]) -> Result<Vec<Option<(Vec<i64>, Vec<f32>)>>, PolicyError> {
        let b = obs.len();
        let n = self.channels * 84 * 84;
        for o in obs {
            if o.len() != n {
                return Err(PolicyError::InputShape {
                    path: self.path.clone(),
                    name: self.input_name.clone(),
                    expected: format!("{n} values per observation"),
                    found: o.len().to_string(),
                });
            }
        }
        let (path, backend) = (self.path.clone(), self.backend.clone());
        let be = |e: ort::Error| PolicyError::Backend { path: path.clone(), backend: backend.clone(), error: Arc::new(e) };
        let shape = [b, self.channels, 84, 84];
        let outputs = match &mut self.input {
            InputBuf::U8(buf) => {
                buf.clear();
                for o in obs {
                    buf.extend_from_slice(o);
                }
                let t = TensorRef::from_array_view((shape, buf.as_slice())).map_err(be)?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
            InputBuf::F32(buf) => {
                buf.clear();
                for o in obs {
                    buf.extend(o.iter().map(|&v| v as f32));
                }
                let t = TensorRef::from_array_view((shape, buf.as_slice())).map_err(be)?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
        }
        .map_err(be)?;
        let mut out = Vec::with_capacity(names.len());
        for name in names {
            let Some(value) = outputs.get(*name) else {
                out.push(None);
                continue;
            };
            let bad = |problem: String| PolicyError::BadOutput { path: path.clone(), name: (*name).into(), problem };
            if let Ok((s, data)) = value.try_extract_tensor::<f32>() {
                out.push(Some((s.to_vec(), data.to_vec())));
            } else if let Ok((s, data)) = value.try_extract_tensor::<i64>() {
                out.push(Some((s.to_vec(), data.iter().map(|&a| a as f32).collect())));
            } else {
                return Err(bad("expected a float32 or int64 tensor".into()));
            }
        }
        Ok(out)
    }

    /// Runs the model on a batch and returns the recognised output, row-major
    /// (`[batch, 4]`, or `[batch]` actions), checked against the contract.
    pub fn infer(&mut self, obs: &[&[u8]]) -> Result<Vec<f32>, PolicyError> {
        let b = obs.len();
        let name = self.output.name();
        let got = self.run_named(obs, &[name])?.pop().flatten();
        let bad = |problem: String| PolicyError::BadOutput { path: self.path.clone(), name: name.into(), problem };
        let (s, data) = got.ok_or_else(|| bad("missing from the run's outputs".into()))?;
        match self.output {
            OutputKind::Logits | OutputKind::QValues => {
                if s.len() != 2 || s[0] as usize != b || s[1] != 4 {
                    return Err(bad(format!("expected shape [{b}, 4], found {s:?}")));
                }
                if let Some(x) = data.iter().find(|x| !x.is_finite()) {
                    return Err(bad(format!("the model produced {x}")));
                }
            }
            OutputKind::Actions => {
                if s.len() != 1 || s[0] as usize != b {
                    return Err(bad(format!("expected shape [{b}], found {s:?}")));
                }
                if let Some(a) = data.iter().find(|a| !(0.0..4.0).contains(*a) || a.fract() != 0.0) {
                    return Err(bad(format!("the model chose action {a}, outside 0..=3")));
                }
            }
        }
        Ok(data)
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The input tensor's name.
    pub fn input_name(&self) -> &str {
        &self.input_name
    }

    /// The names of every output the model declares.
    pub fn output_names(&self) -> Vec<String> {
        self.session.outputs().iter().map(|o| o.name().to_owned()).collect()
    }
}

impl super::Policy for OnnxPolicy {
    fn act(&mut self, batch: &mut [super::Member<'_>], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        let obs: Vec<&[u8]> = batch.iter().map(|m| m.env.observation()).collect();
        let out = self.infer(&obs)?;
        actions.clear();
        for (i, m) in batch.iter_mut().enumerate() {
            actions.push(self.choose(&out, i, m.rng));
        }
        Ok(())
    }
}

impl OnnxPolicy {
    /// Chooses one action per raw observation (`obs[i]` a stacked observation,
    /// `rngs[i]` its episode's stream): what [`super::Policy::act`] does with each env's
    /// observation.
    pub fn act_on(&mut self, obs: &[&[u8]], rngs: &mut [ChaCha8Rng], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        let out = self.infer(obs)?;
        actions.clear();
        for (i, rng) in rngs.iter_mut().take(obs.len()).enumerate() {
            actions.push(self.choose(&out, i, rng));
        }
        Ok(())
    }

    /// The action of row `i` of an [`OnnxPolicy::infer`] output.
    fn choose(&self, out: &[f32], i: usize, rng: &mut ChaCha8Rng) -> u8 {
        let a = match self.output {
            OutputKind::Actions => out[i] as usize,
            _ => self.selection.choose(&out[i * 4..i * 4 + 4], rng),
        };
        a as u8
    }
}
