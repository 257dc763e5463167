//! ONNX policies through `ort`, on the pure-Rust tract backend, or on a real ONNX Runtime
//! loaded at run time when `ORT_DYLIB_PATH` names a `libonnxruntime.so`. One code path
//! serves both: the backend only decides which `OrtApi` `ort` is handed.
//!
//! The model contract is written down in `models/README.md`: one input
//! `[batch, C, 84, 84]` (uint8 or float32 holding raw 0–255 values), outputs recognised by
//! name (`logits`, `q_values` or `actions`), and `bge.*` metadata properties checked
//! against the level before the first step.

use crate::config::EnvConfig;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Something wrong with a model file, or with running it.
#[derive(Debug, Clone, thiserror::Error)]
pub enum PolicyError {
    /// The file could not be read.
    #[error("{path}: cannot read the model: {message}")]
    Io {
        /// The model.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// Not an ONNX model (or a truncated one).
    #[error("{path}: not a valid ONNX model ({message})")]
    NotOnnx {
        /// The model.
        path: PathBuf,
        /// What the decoder said.
        message: String,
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
    #[error("{path}: {backend}: {message}")]
    Backend {
        /// The model.
        path: PathBuf,
        /// tract or onnxruntime.
        backend: String,
        /// What it said.
        message: String,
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

/// How actions are chosen from a model's outputs. Every draw uses the episode's RNG.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Selection {
    /// argmax (lowest index on ties).
    #[default]
    Greedy,
    /// A draw from softmax(logits).
    Sample,
    /// A uniformly random action with probability ε, else argmax.
    Epsilon(f32),
}

/// The backend in use.
#[derive(Debug, Clone)]
pub struct BackendInfo {
    /// `tract` or `onnxruntime (PATH)`.
    pub name: String,
}

static BACKEND: OnceLock<Result<(BackendInfo, ort::environment::Environment), String>> = OnceLock::new();

/// Sets up the process-wide backend once: ONNX Runtime from `ORT_DYLIB_PATH` when it is
/// set, else tract.
pub fn backend() -> Result<&'static BackendInfo, PolicyError> {
    let r = BACKEND.get_or_init(|| {
        let info = match std::env::var("ORT_DYLIB_PATH") {
            Ok(p) if !p.is_empty() => {
                let api = dylib::load(Path::new(&p))?;
                ort::set_api(api);
                BackendInfo { name: format!("onnxruntime ({p})") }
            }
            _ => {
                ort::set_api(ort_tract::api());
                BackendInfo { name: "tract".into() }
            }
        };
        let env = ort::init().with_name("bge").build().map_err(|e| e.to_string())?;
        Ok((info, env))
    });
    match r {
        Ok((info, _)) => Ok(info),
        Err(e) => Err(PolicyError::BackendSetup(e.clone())),
    }
}

fn environment() -> Result<&'static ort::environment::Environment, PolicyError> {
    backend()?;
    match BACKEND.get() {
        Some(Ok((_, env))) => Ok(env),
        Some(Err(e)) => Err(PolicyError::BackendSetup(e.clone())),
        None => Err(PolicyError::BackendSetup("backend not initialised".into())),
    }
}

#[allow(unsafe_code, reason = "loading a C library and calling its entry point is FFI by nature")]
mod dylib {
    use std::path::Path;

    /// Loads `libonnxruntime.so` and returns its `OrtApi` for the API version ort was built for.
    pub fn load(path: &Path) -> Result<ort::sys::OrtApi, String> {
        // SAFETY: loading ONNX Runtime runs its initialisers, which are sound to run once.
        let lib = unsafe { libloading::Library::new(path) }.map_err(|e| format!("ORT_DYLIB_PATH={}: {e}", path.display()))?;
        // SAFETY: `OrtGetApiBase` has this signature in every ONNX Runtime release.
        let get_base: libloading::Symbol<unsafe extern "C" fn() -> *const ort::sys::OrtApiBase> = unsafe { lib.get(b"OrtGetApiBase") }
            .map_err(|e| format!("{}: not an ONNX Runtime library: {e}", path.display()))?;
        // SAFETY: the base pointer is static data owned by the library, which is never unloaded.
        let api = unsafe {
            let base = get_base();
            if base.is_null() {
                return Err(format!("{}: OrtGetApiBase returned null", path.display()));
            }
            let api = ((*base).GetApi)(ort::sys::ORT_API_VERSION);
            if api.is_null() {
                return Err(format!(
                    "{}: this ONNX Runtime does not offer API version {} (too old)",
                    path.display(),
                    ort::sys::ORT_API_VERSION
                ));
            }
            std::ptr::read(api)
        };
        // The API's function pointers live in the library: keep it loaded for the process.
        std::mem::forget(lib);
        Ok(api)
    }
}

/// The `bge.*` metadata of a model (SPEC §10, `models/README.md`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelMeta {
    /// `bge.algo`: ppo, a2c or dqn.
    pub algo: Option<String>,
    /// `bge.obs`, parsed.
    pub obs: Option<ObsMeta>,
    /// `bge.level`.
    pub level: Option<String>,
    /// Every metadata property, as stored.
    pub all: Vec<(String, String)>,
}

/// The observation settings a model was trained with.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct ObsMeta {
    /// `agent_history_len`.
    pub history_len: u32,
    /// `grayscale`.
    pub grayscale: bool,
    /// `transpose`.
    pub transpose: bool,
    /// `agent_act_repeat`.
    pub act_repeat: u32,
}

/// Reads the metadata properties straight from the model's protobuf (tract's ort
/// backend does not expose them), which also tells a non-ONNX file early.
pub fn read_meta(path: &Path, bytes: &[u8]) -> Result<ModelMeta, PolicyError> {
    meta_of(path, &super::onnx_check::decode(path, bytes)?)
}

/// The `bge.*` metadata of a decoded model.
pub(crate) fn meta_of(path: &Path, m: &super::onnx_check::pb::ModelProto) -> Result<ModelMeta, PolicyError> {
    let all: Vec<(String, String)> = m.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect();
    let get = |k: &str| all.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone());
    let obs = match get("bge.obs") {
        Some(text) => Some(serde_json::from_str::<ObsMeta>(&text).map_err(|e| PolicyError::BadOutput {
            path: path.to_owned(),
            name: "bge.obs".into(),
            problem: format!("metadata is not the expected JSON ({e}): {text}"),
        })?),
        None => None,
    };
    Ok(ModelMeta { algo: get("bge.algo"), obs, level: get("bge.level"), all })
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
    crate::util::read_bounded(path, crate::limits::MAX_MODEL_BYTES).map_err(|e| PolicyError::Io { path: path.to_owned(), message: e.to_string() })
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
        let model = super::onnx_check::decode(path, &bytes)?;
        let meta = meta_of(path, &model)?;
        super::onnx_check::check_model(path, &model)?;
        let backend = backend()?.name.clone();
        let be = |message: String| PolicyError::Backend { path: path.to_owned(), backend: backend.clone(), message };
        let session = Session::builder(environment()?)
            .map_err(|e| be(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| be(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| be(e.to_string()))?
            .commit_from_memory(&bytes)
            .map_err(|e| be(e.to_string()))?;
        let inputs = session.inputs();
        let expected = "one tensor of uint8 or float32 shaped [batch, C, 84, 84]".to_owned();
        if inputs.len() != 1 {
            let names: Vec<_> = inputs.iter().map(|i| format!("`{}`", i.name())).collect();
            return Err(PolicyError::InputShape {
                path: path.to_owned(),
                name: names.join(", "),
                expected,
                found: format!("{} inputs", inputs.len()),
            });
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
        Ok(OnnxPolicy {
            path: path.to_owned(),
            session,
            backend,
            input_name,
            input,
            channels,
            output,
            selection,
            meta,
            sha256,
        })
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
            return Err(mismatch("bge.level (pass --any-level to evaluate it on another level)", l.clone(), want.to_owned()));
        }
        Ok(warnings)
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
        let be = |message: String| PolicyError::Backend { path: path.clone(), backend: backend.clone(), message };
        let shape = [b, self.channels, 84, 84];
        let outputs = match &mut self.input {
            InputBuf::U8(buf) => {
                buf.clear();
                for o in obs {
                    buf.extend_from_slice(o);
                }
                let t = TensorRef::from_array_view((shape, buf.as_slice())).map_err(|e| be(e.to_string()))?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
            InputBuf::F32(buf) => {
                buf.clear();
                for o in obs {
                    buf.extend(o.iter().map(|&v| v as f32));
                }
                let t = TensorRef::from_array_view((shape, buf.as_slice())).map_err(|e| be(e.to_string()))?;
                self.session.run(ort::inputs![self.input_name.as_str() => t])
            }
        }
        .map_err(|e| be(e.to_string()))?;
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

/// argmax, lowest index on ties.
pub fn argmax(xs: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// A draw from softmax(logits).
pub fn sample_softmax(logits: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let w: Vec<f64> = logits.iter().map(|&l| ((l - m) as f64).exp()).collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, wi) in w.iter().enumerate() {
        if u < *wi {
            return i;
        }
        u -= wi;
    }
    w.len() - 1
}

impl super::Policy for OnnxPolicy {
    fn act(&mut self, envs: &[&crate::env::Env], rngs: &mut [ChaCha8Rng], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        let obs: Vec<&[u8]> = envs.iter().map(|e| e.observation()).collect();
        self.act_on(&obs, rngs, actions)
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
            let a = match self.output {
                OutputKind::Actions => out[i] as usize,
                _ => {
                    let row = &out[i * 4..i * 4 + 4];
                    match self.selection {
                        Selection::Greedy => argmax(row),
                        Selection::Sample => sample_softmax(row, rng),
                        Selection::Epsilon(e) => {
                            if rng.random::<f32>() < e { rng.random_range(0..4) } else { argmax(row) }
                        }
                    }
                }
            };
            actions.push(a as u8);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn argmax_takes_the_first_of_ties() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, 0.0]), 1);
    }

    #[test]
    fn softmax_sampling_follows_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0; 4];
        for _ in 0..4000 {
            counts[sample_softmax(&[0.0, (3.0f32).ln(), f32::NEG_INFINITY, 0.0], &mut rng)] += 1;
        }
        assert_eq!(counts[2], 0);
        assert!(counts[1] > 2 * counts[0] && counts[1] > 2 * counts[3], "{counts:?}");
    }

    #[test]
    fn garbage_is_not_onnx() {
        let e = read_meta(Path::new("x.onnx"), b"hello, not a model").unwrap_err();
        assert!(matches!(e, PolicyError::NotOnnx { .. }), "{e}");
    }
}
