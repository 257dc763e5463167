//! The Python module `bge._bge` (feature `python`): native environments over [`Env`] and
//! [`VectorEnv`]. The Gymnasium and Stable-Baselines3 classes in `python/bge/` wrap these.
//! The GIL is released while stepping; vector observations go straight into one
//! preallocated numpy array.

use crate::config::Value;
use crate::env::{CurriculumMode, Env, EnvError, Info};
use crate::level::{Level, LevelError};
use crate::sim::Outcome;
use crate::vector::{Autoreset, StepOut, VectorEnv};
use numpy::{PyArray1, PyArray2, PyArray3, PyArray4, PyArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyIndexError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyString};

/// Writes a preallocated numpy buffer in place through `f` and returns it: the binding's
/// "same array every call" outputs.
fn fill_in_place<'py, T: numpy::Element, D: numpy::ndarray::Dimension>(
    a: Bound<'py, numpy::PyArray<T, D>>,
    f: impl FnOnce(&mut [T]) -> PyResult<()>,
) -> PyResult<Bound<'py, numpy::PyArray<T, D>>> {
    {
        let mut rw = a.readwrite();
        f(rw.as_slice_mut().map_err(|e| PyRuntimeError::new_err(e.to_string()))?)?;
    }
    Ok(a)
}

fn to_py_err(e: EnvError) -> PyErr {
    match e {
        EnvError::Level(LevelError::Io { path, error }) if error.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(format!("{}: no such level file", path.display()))
        }
        EnvError::NeedsReset => PyRuntimeError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn value_of(key: &str, v: &Bound<'_, PyAny>) -> PyResult<Value> {
    if v.is_instance_of::<PyBool>() {
        Ok(Value::Bool(v.extract()?))
    } else if v.is_instance_of::<PyInt>() {
        Ok(Value::Int(v.extract()?))
    } else if v.is_instance_of::<PyFloat>() {
        Ok(Value::Float(v.extract()?))
    } else if v.is_instance_of::<PyString>() {
        Ok(Value::Str(v.extract()?))
    } else if let Ok(i) = v.extract::<i128>() {
        Ok(Value::Int(i))
    } else if let Ok(x) = v.extract::<f64>() {
        Ok(Value::Float(x))
    } else {
        Err(PyTypeError::new_err(format!("`{key}`: expected a bool, int, float or str, found {}", v.get_type().name()?)))
    }
}

fn level_with(path: &str, overrides: Option<&Bound<'_, PyDict>>) -> PyResult<Level> {
    let level = Level::load(path).map_err(|e| to_py_err(EnvError::Level(e)))?;
    let mut ov = Vec::new();
    if let Some(d) = overrides {
        for (k, v) in d.iter() {
            let key: String = k.extract()?;
            ov.push((key.clone(), value_of(&key, &v)?));
        }
    }
    level.with_overrides(&ov).map_err(|e| PyValueError::new_err(format!("{path}: {e}")))
}

fn curriculum_mode(s: &str) -> PyResult<CurriculumMode> {
    match s {
        "progress" => Ok(CurriculumMode::Progress),
        "final" => Ok(CurriculumMode::Final),
        other => Err(PyValueError::new_err(format!("curriculum must be \"progress\" or \"final\", found {other:?}"))),
    }
}

fn action_of(a: &Bound<'_, PyAny>) -> PyResult<i64> {
    if a.is_instance_of::<PyBool>() || a.is_instance_of::<PyFloat>() {
        return Err(PyValueError::new_err(format!("invalid action {a}: the actions are the integers 0..=3")));
    }
    a.extract::<i64>().map_err(|_| PyValueError::new_err(format!("invalid action {a}: the actions are the integers 0..=3")))
}

/// A serde value as a Python object: None, bool, int, float, str, list or dict.
fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value as J;
    Ok(match v {
        J::Null => py.None().into_bound(py),
        J::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        J::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => u.into_pyobject(py)?.into_any(),
            (None, Some(i)) => i.into_pyobject(py)?.into_any(),
            _ => PyFloat::new(py, n.as_f64().unwrap_or(f64::NAN)).into_any(),
        },
        J::String(t) => PyString::new(py, t).into_any(),
        J::Array(xs) => {
            let items = xs.iter().map(|x| json_to_py(py, x)).collect::<PyResult<Vec<_>>>()?;
            pyo3::types::PyList::new(py, items)?.into_any()
        }
        J::Object(m) => {
            let d = PyDict::new(py);
            for (k, x) in m {
                d.set_item(k, json_to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// An [`Info`]'s serde form as a JSON object (its fields are the info dict's keys).
fn info_object(info: &Info) -> PyResult<serde_json::Map<String, serde_json::Value>> {
    match serde_json::to_value(info) {
        Ok(serde_json::Value::Object(m)) => Ok(m),
        Ok(other) => Err(PyRuntimeError::new_err(format!("an info serialised as {other}, not an object"))),
        Err(e) => Err(PyRuntimeError::new_err(e.to_string())),
    }
}

/// Gymnasium's info dict of one step: [`Info`]'s own serde form, so that the keys are
/// declared once, on the struct.
fn info_dict<'py>(py: Python<'py>, info: &Info) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in info_object(info)? {
        d.set_item(k, json_to_py(py, &v)?)?;
    }
    Ok(d)
}

fn config_dict<'py>(py: Python<'py>, env: &Env) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (key, value) in env.config().values() {
        match value {
            Value::Bool(b) => d.set_item(key, b)?,
            Value::Int(i) => d.set_item(key, i)?,
            Value::Float(x) => d.set_item(key, x)?,
            Value::Str(s) => d.set_item(key, s)?,
        }
    }
    Ok(d)
}

/// A saved simulation state ([`crate::sim::exact::SimState`]): `Env.get_state()` gives one,
/// `Env.set_state(s)` loads it. It pickles (as its versioned bytes), so a state can go to
/// another process.
#[pyclass(module = "bge._bge", name = "SimState", frozen)]
struct PySimState {
    state: crate::sim::exact::SimState,
}

fn state_err(e: crate::sim::exact::StateError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

#[pymethods]
impl PySimState {
    /// The versioned serde form (what a pickle holds).
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let b = self.state.to_bytes().map_err(state_err)?;
        Ok(PyBytes::new(py, &b))
    }

    /// A state from `to_bytes()`'s form.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        Ok(PySimState { state: crate::sim::exact::SimState::from_bytes(data).map_err(state_err)? })
    }

    /// The level it was saved in.
    #[getter]
    fn level_name(&self) -> String {
        self.state.level_name().to_owned()
    }

    /// The agent step it was saved at (`None` before the first reset).
    #[getter]
    fn step(&self) -> Option<u32> {
        self.state.step()
    }

    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let py = slf.py();
        let from = slf.getattr("from_bytes")?;
        Ok((from, (slf.get().to_bytes(py)?,)))
    }

    fn __repr__(&self) -> String {
        format!("SimState(level={:?}, step={:?})", self.state.level_name(), self.state.step())
    }
}

/// One environment.
#[pyclass(module = "bge._bge", name = "NativeEnv")]
struct NativeEnv {
    env: Env,
    expert: crate::policy::Expert,
}

#[pymethods]
impl NativeEnv {
    #[new]
    #[pyo3(signature = (level, overrides=None, curriculum="progress"))]
    fn new(level: &str, overrides: Option<&Bound<'_, PyDict>>, curriculum: &str) -> PyResult<Self> {
        let lvl = level_with(level, overrides)?;
        let mut env = Env::new(lvl).map_err(to_py_err)?;
        env.set_curriculum_mode(curriculum_mode(curriculum)?);
        Ok(NativeEnv { env, expert: crate::policy::Expert::new() })
    }

    /// `(channels, 84, 84)`.
    #[getter]
    fn obs_shape(&self) -> (usize, usize, usize) {
        let s = self.env.obs_shape();
        (s[0], s[1], s[2])
    }

    /// The level's name.
    #[getter]
    fn level_name(&self) -> String {
        self.env.level().name.clone()
    }

    /// The SPEC §7 parameters in force.
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config_dict(py, &self.env)
    }

    /// Starts an episode: `(obs, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyArray3<u8>>, Bound<'py, PyDict>)> {
        let env = &mut self.env;
        let info = py.detach(|| env.reset(seed)).map_err(to_py_err)?;
        Ok((self.obs(py)?, info_dict(py, &info)?))
    }

    /// One step: `(obs, reward, terminated, truncated, info)`.
    fn step<'py>(&mut self, py: Python<'py>, action: &Bound<'py, PyAny>) -> PyResult<(Bound<'py, PyArray3<u8>>, f64, bool, bool, Bound<'py, PyDict>)> {
        let a = action_of(action)?;
        let env = &mut self.env;
        let r = py.detach(|| env.step(a)).map_err(to_py_err)?;
        Ok((self.obs(py)?, r.record.reward as f64, r.record.terminated, r.record.truncated, info_dict(py, &r.info)?))
    }

    /// A copy of the current observation.
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let s = self.env.obs_shape();
        let a = PyArray1::from_slice(py, self.env.observation());
        a.reshape([s[0], s[1], s[2]])
    }

    /// The 800 × 800 RGB frame, `uint8 [800, 800, 3]`.
    fn render<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let frame = self.env.render().ok_or_else(|| PyRuntimeError::new_err("call reset() before render()"))?;
        PyArray1::from_vec(py, frame).reshape([800, 800, 3])
    }

    /// The state vector (float32, documented in `levels/README.md`).
    fn state<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let mut v = vec![0.0f32; self.env.state_len()];
        self.env.write_state(&mut v);
        PyArray1::from_vec(py, v)
    }

    /// Length of the state vector.
    #[getter]
    fn state_len(&self) -> usize {
        self.env.state_len()
    }

    /// Turns the pixel observation on or off (off: no raster, the observation stays zero).
    fn set_pixels(&mut self, on: bool) {
        self.env.set_pixels(on);
    }

    /// The privileged expert's action for the current state.
    fn expert_action(&mut self) -> i64 {
        self.expert.action(&self.env).index() as i64
    }

    /// Everything that decides the future (`SimState`).
    fn get_state(&self) -> PySimState {
        PySimState { state: self.env.save_state() }
    }

    /// Loads a state saved by an environment of the same level: it continues exactly as that
    /// one did. `ValueError` for a state of another level.
    fn set_state(&mut self, py: Python<'_>, state: &PySimState) -> PyResult<()> {
        let env = &mut self.env;
        let s = &state.state;
        py.detach(|| env.load_state(s)).map_err(to_py_err)
    }

    /// Every body's pose and velocity: a list of `(name, (x, y, angle), (vx, vy, w))`.
    fn body_states(&mut self) -> Vec<(String, (f32, f32, f32), (f32, f32, f32))> {
        self.env
            .body_states()
            .into_iter()
            .map(|b| (b.name.to_string(), (b.pose[0], b.pose[1], b.pose[2]), (b.velocity[0], b.velocity[1], b.velocity[2])))
            .collect()
    }
}

/// Many environments stepped in Rust threads, writing into preallocated numpy arrays.
#[pyclass(module = "bge._bge", name = "NativeVectorEnv")]
struct NativeVectorEnv {
    vec: VectorEnv,
    obs: Py<PyArray4<u8>>,
    final_obs: Py<PyArray4<u8>>,
    rewards: Py<PyArray1<f32>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    states: Py<PyArray2<f32>>,
    final_states: Py<PyArray2<f32>>,
    expert: Py<PyArray1<i64>>,
    actions: Vec<i64>,
}

#[pymethods]
impl NativeVectorEnv {
    #[new]
    #[pyo3(signature = (num_envs, level, overrides=None, curriculum="progress", threads=None, autoreset="next_step"))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        level: &str,
        overrides: Option<&Bound<'_, PyDict>>,
        curriculum: &str,
        threads: Option<usize>,
        autoreset: &str,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let mode = match autoreset {
            "next_step" => Autoreset::NextStep,
            "same_step" => Autoreset::SameStep,
            other => return Err(PyValueError::new_err(format!("autoreset must be \"next_step\" or \"same_step\", found {other:?}"))),
        };
        let lvl = level_with(level, overrides)?;
        // Before anything is allocated (and after the count's own bound, which VectorEnv::new
        // names): more than the machine has is an error, a lot a warning.
        if num_envs as u64 <= crate::limits::MAX_VECTOR_ENVS {
            match crate::limits::check_env_memory(num_envs as u64) {
                Err(e) => return Err(pyo3::exceptions::PyMemoryError::new_err(e)),
                Ok(Some(w)) => {
                    let msg = std::ffi::CString::new(w).unwrap_or_default();
                    PyErr::warn(py, py.get_type::<pyo3::exceptions::PyUserWarning>().as_any(), &msg, 1)?;
                }
                Ok(None) => {}
            }
        }
        let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).min(num_envs);
        let c = lvl.config.obs_channels();
        let vec = VectorEnv::new(&lvl, num_envs, threads, mode, curriculum_mode(curriculum)?).map_err(to_py_err)?;
        let shape = [num_envs, c, 84, 84];
        let state_len = vec.state_len();
        Ok(NativeVectorEnv {
            vec,
            obs: PyArray4::zeros(py, shape, false).unbind(),
            final_obs: PyArray4::zeros(py, shape, false).unbind(),
            rewards: PyArray1::zeros(py, num_envs, false).unbind(),
            terminated: PyArray1::zeros(py, num_envs, false).unbind(),
            truncated: PyArray1::zeros(py, num_envs, false).unbind(),
            states: PyArray2::zeros(py, [num_envs, state_len], false).unbind(),
            final_states: PyArray2::zeros(py, [num_envs, state_len], false).unbind(),
            expert: PyArray1::zeros(py, num_envs, false).unbind(),
            actions: vec![0; num_envs],
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.vec.len()
    }

    /// `(channels, 84, 84)` of one environment.
    #[getter]
    fn obs_shape(&self) -> (usize, usize, usize) {
        let s = self.vec.env(0).obs_shape();
        (s[0], s[1], s[2])
    }

    /// The SPEC §7 parameters in force.
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        config_dict(py, self.vec.env(0))
    }

    /// The preallocated buffers: `(obs, rewards, terminated, truncated, final_obs)`. Every
    /// `reset`/`step` overwrites them in place.
    fn buffers<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray4<u8>>, Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray4<u8>>) {
        (
            self.obs.bind(py).clone(),
            self.rewards.bind(py).clone(),
            self.terminated.bind(py).clone(),
            self.truncated.bind(py).clone(),
            self.final_obs.bind(py).clone(),
        )
    }

    /// Resets every environment; `seeds` is one seed (environment i gets seed + i), a list,
    /// or None (each continues its own stream).
    #[pyo3(signature = (seeds=None))]
    fn reset(&mut self, py: Python<'_>, seeds: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let n = self.vec.len();
        let seeds: Vec<Option<u64>> = match seeds {
            None => vec![None; n],
            Some(s) if s.is_none() => vec![None; n],
            Some(s) => {
                if let Ok(base) = s.extract::<u64>() {
                    // Environment i gets seed + i: a seed so near 2^64 that this would wrap
                    // (and give two runs overlapping seeds) is refused.
                    if base.checked_add(n.saturating_sub(1) as u64).is_none() {
                        return Err(PyValueError::new_err(format!(
                            "seed {base}: environment i is seeded with seed + i, and seed + {} passes 2^64 - 1; give a smaller seed or one seed per environment",
                            n.saturating_sub(1)
                        )));
                    }
                    (0..n).map(|i| Some(base + i as u64)).collect()
                } else {
                    let list: Vec<Option<u64>> = s.extract().map_err(|_| PyValueError::new_err("seed must be an int, a list of ints, or None"))?;
                    if list.len() != n {
                        return Err(PyValueError::new_err(format!("expected {n} seeds, found {}", list.len())));
                    }
                    list
                }
            }
        };
        let obs = self.obs.bind(py);
        let mut rw = obs.readwrite();
        let obs = rw.as_slice_mut().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let vec = &mut self.vec;
        py.detach(|| vec.reset(&seeds, obs)).map_err(to_py_err)
    }

    /// Steps every environment with its action (an int array of length num_envs).
    fn step(&mut self, py: Python<'_>, actions: &Bound<'_, PyAny>) -> PyResult<()> {
        let n = self.vec.len();
        let arr = numpy::ndarray::Array1::<i64>::from(actions.try_iter()?.map(|a| action_of(&a?)).collect::<PyResult<Vec<i64>>>()?);
        if arr.len() != n {
            return Err(PyValueError::new_err(format!("expected {n} actions, one per environment, found {}", arr.len())));
        }
        self.actions.copy_from_slice(arr.as_slice().unwrap_or(&[]));
        let (obs, fo, r, te, tr) = (self.obs.bind(py), self.final_obs.bind(py), self.rewards.bind(py), self.terminated.bind(py), self.truncated.bind(py));
        let (mut obs, mut fo, mut r, mut te, mut tr) = (obs.readwrite(), fo.readwrite(), r.readwrite(), te.readwrite(), tr.readwrite());
        let e = |e: numpy::AsSliceError| PyRuntimeError::new_err(e.to_string());
        let out = StepOut {
            obs: obs.as_slice_mut().map_err(e)?,
            rewards: r.as_slice_mut().map_err(e)?,
            terminated: te.as_slice_mut().map_err(e)?,
            truncated: tr.as_slice_mut().map_err(e)?,
            final_obs: Some(fo.as_slice_mut().map_err(e)?),
        };
        let (vec, actions) = (&mut self.vec, &self.actions);
        py.detach(|| vec.step(actions, out)).map_err(to_py_err)
    }

    /// Length of one environment's state vector.
    #[getter]
    fn state_len(&self) -> usize {
        self.vec.state_len()
    }

    /// Turns the pixel observations on or off (off: no raster; the obs buffer stays zero).
    fn set_pixels(&mut self, on: bool) {
        self.vec.set_pixels(on);
    }

    /// Writes every environment's state vector into the preallocated `[num_envs, D]`
    /// float32 buffer and returns it (the same array every call).
    fn states<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        fill_in_place(self.states.bind(py).clone(), |out| {
            self.vec.write_states(out);
            Ok(())
        })
    }

    /// With same_step autoreset: the state vector each episode that ended in the last step
    /// ended on (what `states()` shows for it is already the next episode's), written into a
    /// preallocated `[num_envs, D]` float32 buffer and returned (the same array every call;
    /// rows of environments whose episode did not end keep their old values).
    fn final_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        fill_in_place(self.final_states.bind(py).clone(), |out| {
            self.vec.write_final_states(out);
            Ok(())
        })
    }

    /// Length of one environment's flat snapshot (`snapshots()`, `restore()`).
    #[getter]
    fn snapshot_len(&self) -> usize {
        self.vec.snapshot_len()
    }

    /// Every environment's current bodies and friction as flat float32 rows, `[num_envs,
    /// snapshot_len]` (a new array): what a demonstration stores to start episodes from.
    fn snapshots<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let (n, d) = (self.vec.len(), self.vec.snapshot_len());
        let mut out = vec![0.0f32; n * d];
        self.vec.write_snapshots(&mut out);
        numpy::ndarray::Array2::from_shape_vec((n, d), out).map(|a| PyArray2::from_owned_array(py, a)).unwrap_or_else(|_| PyArray2::zeros(py, [n, d], false))
    }

    /// Environment `i`'s state (`SimState`).
    fn get_state(&self, i: usize) -> PyResult<PySimState> {
        let n = self.vec.len();
        self.vec.save_state(i).map(|state| PySimState { state }).ok_or_else(|| PyIndexError::new_err(format!("no environment {i} (there are {n})")))
    }

    /// Loads a state (of this level) into environment `i`; its row of the obs buffer is
    /// rewritten. It continues exactly as the environment that saved it.
    fn set_state(&mut self, py: Python<'_>, i: usize, state: &PySimState) -> PyResult<()> {
        let obs = self.obs.bind(py);
        let mut rw = obs.readwrite();
        let obs = rw.as_slice_mut().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.vec.load_state(i, &state.state, obs).map_err(to_py_err)
    }

    /// Starts environment `i`'s episode anew from one row of `snapshots()` (of this level):
    /// the bodies go where it says, and the episode restarts there as after a reset. Its
    /// row of the obs buffer is rewritten; call `states()` for its state vector. A row of
    /// the wrong length or with values no episode can have is refused.
    fn restore(&mut self, py: Python<'_>, i: usize, row: numpy::PyReadonlyArray1<'_, f32>) -> PyResult<()> {
        let flat = row.as_slice().map_err(|e| PyValueError::new_err(e.to_string()))?.to_vec();
        let obs = self.obs.bind(py);
        let mut rw = obs.readwrite();
        let obs = rw.as_slice_mut().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        self.vec.restore(i, &flat, obs).map_err(to_py_err)
    }

    /// The privileged expert's action for environment `i`'s current state alone.
    fn expert_action(&mut self, py: Python<'_>, i: usize) -> PyResult<i64> {
        let vec = &mut self.vec;
        py.detach(|| vec.expert_action(i)).ok_or_else(|| PyValueError::new_err(format!("no environment {i}")))
    }

    /// The privileged expert's action for every environment's current state, written into
    /// a preallocated int64 buffer and returned (the same array every call).
    fn expert_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let vec = &mut self.vec;
        fill_in_place(self.expert.bind(py).clone(), |out| py.detach(|| vec.expert_actions(out)).map_err(to_py_err))
    }

    /// Sets how many steps the expert's rollouts look ahead (0: its reactive controller
    /// alone; default 32). At most `limits::MAX_EXPERT_HORIZON`.
    fn set_expert_horizon(&mut self, horizon: usize) -> PyResult<()> {
        let max = crate::limits::MAX_EXPERT_HORIZON;
        if horizon as u64 > max {
            return Err(PyValueError::new_err(format!("horizon must lie in 0..={max}, found {horizon}")));
        }
        self.vec.set_expert_horizon(horizon);
        Ok(())
    }

    /// The expert's rollout score of each action for every environment's current state,
    /// float32 `[num_envs, 4]` (higher is better; ties show which actions are equivalent).
    fn expert_scores<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let n = self.vec.len();
        let mut out = vec![0f32; n * 4];
        let vec = &mut self.vec;
        py.detach(|| vec.expert_scores(&mut out)).map_err(to_py_err)?;
        numpy::ndarray::Array2::from_shape_vec((n, 4), out).map(|a| PyArray2::from_owned_array(py, a)).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The info dict of each environment's last step or reset.
    fn infos<'py>(&self, py: Python<'py>) -> PyResult<Vec<Option<Bound<'py, PyDict>>>> {
        self.vec.infos().map(|i| i.map(|i| info_dict(py, i)).transpose()).collect()
    }

    /// The infos of the last step as Gymnasium's vector dict, one entry per [`Info`] field
    /// (its serde form, as [`info_dict`]), each with its `_key` mask: a bool, int64 or
    /// float64 array where every environment's value is one, else an object array
    /// (`left_world`'s text or None, `curriculum`'s dict or None). An environment that has
    /// not started reports the default info.
    fn info_arrays<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        use serde_json::Value as J;
        let rows = self.vec.infos().map(|i| info_object(&i.cloned().unwrap_or_default())).collect::<PyResult<Vec<_>>>()?;
        let d = PyDict::new(py);
        let mask = PyArray1::from_vec(py, vec![true; rows.len()]);
        let keys: Vec<String> = rows.first().map(|r| r.keys().cloned().collect()).unwrap_or_default();
        for key in keys {
            let col: Vec<&J> = rows.iter().map(|r| r.get(&key).unwrap_or(&J::Null)).collect();
            if col.iter().all(|v| v.is_boolean()) {
                d.set_item(&key, PyArray1::from_vec(py, col.iter().map(|v| v.as_bool().unwrap_or(false)).collect()))?;
            } else if col.iter().all(|v| v.is_i64() || v.is_u64()) {
                let ints = col
                    .iter()
                    .map(|v| v.as_i64().ok_or_else(|| PyRuntimeError::new_err(format!("{key}: {v} does not fit int64"))))
                    .collect::<PyResult<Vec<i64>>>()?;
                d.set_item(&key, PyArray1::from_vec(py, ints))?;
            } else if col.iter().all(|v| v.is_number()) {
                d.set_item(&key, PyArray1::from_vec(py, col.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect()))?;
            } else {
                let objs = col.iter().map(|v| json_to_py(py, v).map(Bound::unbind)).collect::<PyResult<Vec<Py<PyAny>>>>()?;
                d.set_item(&key, PyArray1::from_vec(py, objs))?;
            }
            d.set_item(format!("_{key}"), mask.clone())?;
        }
        Ok(d)
    }

    /// With same_step autoreset: the info of the step that ended each episode (None where none ended).
    fn final_infos<'py>(&self, py: Python<'py>) -> PyResult<Vec<Option<Bound<'py, PyDict>>>> {
        self.vec.final_infos().map(|i| i.map(|i| info_dict(py, i)).transpose()).collect()
    }

    /// Per environment: whether its last step was a next-step autoreset.
    fn was_reset(&self) -> Vec<bool> {
        self.vec.was_reset().collect()
    }

    /// `is_success` of each environment's last step, as a list of bools (cheap).
    fn successes(&self) -> Vec<bool> {
        self.vec.infos().map(|i| i.is_some_and(|i| i.is_success)).collect()
    }

    /// The 800 × 800 RGB frame of environment `i`.
    fn render<'py>(&mut self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyArray3<u8>>> {
        if i >= self.vec.len() {
            return Err(PyValueError::new_err(format!("no environment {i}")));
        }
        let frame = self.vec.render(i).ok_or_else(|| PyRuntimeError::new_err("call reset() before render()"))?;
        PyArray1::from_vec(py, frame).reshape([800, 800, 3])
    }
}

/// A recording (`bge eval --record`), read one episode at a time through its chunk index:
/// demonstrations for imitation without holding every frame of the file in memory.
#[pyclass(module = "bge._bge", name = "Recording")]
struct PyRecording {
    rec: crate::record::read::IndexedRecording,
}

#[pymethods]
impl PyRecording {
    #[new]
    fn new(py: Python<'_>, path: &str) -> PyResult<Self> {
        let p = std::path::Path::new(path);
        // Only a missing path is "not found": a FIFO or a directory is refused by the reader,
        // which names what it is, without blocking.
        if std::fs::symlink_metadata(p).is_err() {
            return Err(PyFileNotFoundError::new_err(format!("{path}: no such recording")));
        }
        let rec = crate::record::read::IndexedRecording::open(p).map_err(|e| PyValueError::new_err(e.to_string()))?;
        warn_layout(py, &rec.path, &rec.problems)?;
        Ok(PyRecording { rec })
    }

    /// How the file's messages are laid out wrong, as far as opening it shows (headers
    /// numbered out of order or twice): empty for a file BGE wrote. Each is also a
    /// `UserWarning` when the file is opened; `bge verify` refuses such a file.
    #[getter]
    fn problems(&self) -> Vec<String> {
        self.rec.problems.clone()
    }

    fn __len__(&self) -> usize {
        self.rec.episodes.len()
    }

    /// Whether the file ended early (a killed recorder): what is here is every complete chunk.
    #[getter]
    fn truncated(&self) -> bool {
        self.rec.truncated
    }

    /// How the file ends early (where it is cut, what is lost), or None for a complete file.
    #[getter]
    fn cut(&self) -> Option<String> {
        self.rec.cut.clone()
    }

    /// Episode `k`: `(frames, actions, outcome, policy)`. `frames` is uint8
    /// `[steps + 1, C, 84, 84]`, the newest observation frame after the reset and after
    /// each step; `actions[t]` (int64, `[steps]`) is the action taken from frame `t`;
    /// `outcome` is "success", "failure", "truncated" or None (cut off).
    fn episode<'py>(&self, py: Python<'py>, k: usize) -> PyResult<(Bound<'py, PyArray4<u8>>, Bound<'py, PyArray1<i64>>, Option<String>, String)> {
        if k >= self.rec.episodes.len() {
            return Err(PyValueError::new_err(format!("{}: no episode {k} (it has {})", self.rec.path.display(), self.rec.episodes.len())));
        }
        let (ep, problems) = self.rec.load_checked(k).map_err(|e| PyValueError::new_err(e.to_string()))?;
        warn_layout(py, &self.rec.path, &problems)?;
        let c = ep.header.config.frame_channels();
        let n = crate::observe::OBS_SIZE * crate::observe::OBS_SIZE;
        let t = ep.frames.len();
        let mut planar = vec![0u8; t * c * n];
        for (i, f) in ep.frames.iter().enumerate() {
            if f.len() != n * c {
                return Err(PyValueError::new_err(format!("{}: episode {k}: frame {i} has {} bytes, expected {}", self.rec.path.display(), f.len(), n * c)));
            }
            let base = i * c * n;
            for (j, px) in f.chunks_exact(c).enumerate() {
                for (ch, v) in px.iter().enumerate() {
                    planar[base + ch * n + j] = *v;
                }
            }
        }
        let actions: Vec<i64> = ep.steps.iter().filter_map(|s| s.record.action.map(|a| a as i64)).collect();
        let outcome = ep.header.outcome.map(|o| o.name().to_owned());
        let frames = PyArray1::from_vec(py, planar).reshape([t, c, crate::observe::OBS_SIZE, crate::observe::OBS_SIZE])?;
        Ok((frames, PyArray1::from_vec(py, actions), outcome, ep.header.policy.clone()))
    }
}

/// A `UserWarning` per layout problem of a recording (it still reads; `bge verify`
/// refuses it).
fn warn_layout(py: Python<'_>, path: &std::path::Path, problems: &[String]) -> PyResult<()> {
    for p in problems {
        let msg = std::ffi::CString::new(format!("{}: {p} (bge verify refuses this file)", path.display()).replace('\0', "?")).unwrap_or_default();
        PyErr::warn(py, py.get_type::<pyo3::exceptions::PyUserWarning>().as_any(), &msg, 1)?;
    }
    Ok(())
}

/// The test seed of `bge suite` (`levels/suite.json`): no training, tuning or
/// model-selection loop may evaluate on it.
#[pyfunction]
fn suite_test_seed() -> PyResult<u64> {
    crate::cli::suite::suite().map(|d| d.test_seed).map_err(|e| PyValueError::new_err(format!("{e:#}")))
}

/// The state vector's layout for a level with `clutter_items` clutter slots, from the one
/// table in [`crate::state`]: a dict of `head` and `slot` (each a dict of field name ->
/// `(start, stop)`, in order; a slot's are offsets into the slot), `head_len`, `slot_len`,
/// `clutter_items` and `len` (the vector's length).
#[pyfunction]
fn state_layout<'py>(py: Python<'py>, clutter_items: u32) -> PyResult<Bound<'py, PyDict>> {
    use crate::state::{CLUTTER_FIELDS, HEAD_FIELDS, HEAD_LAYOUT, SLOT_LAYOUT};
    if clutter_items > crate::config::MAX_CLUTTER_ITEMS {
        return Err(PyValueError::new_err(format!("clutter_items must be at most {}, found {clutter_items}", crate::config::MAX_CLUTTER_ITEMS)));
    }
    let table = |fields: &[crate::state::Field]| -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for f in fields {
            d.set_item(f.name, (f.start, f.start + f.len))?;
        }
        Ok(d)
    };
    let d = PyDict::new(py);
    d.set_item("head", table(&HEAD_LAYOUT)?)?;
    d.set_item("slot", table(&SLOT_LAYOUT)?)?;
    d.set_item("head_len", HEAD_FIELDS)?;
    d.set_item("slot_len", CLUTTER_FIELDS)?;
    d.set_item("clutter_items", clutter_items)?;
    d.set_item("len", HEAD_FIELDS + CLUTTER_FIELDS * clutter_items as usize)?;
    Ok(d)
}

/// The seed of episode `i` of a run seeded with `run_seed`, as `bge eval` uses it.
#[pyfunction]
fn episode_seed(run_seed: u64, i: u64) -> u64 {
    crate::util::episode_seed(run_seed, i)
}

/// The SPEC §9 metrics of a set of finished episodes, computed by the evaluator's own code
/// (`bge eval`'s table): `rewards` and `lengths` per episode, and each `outcome` as
/// "success", "failure" or "truncated". A dict of `episodes`, `mean_reward`, `std_reward`,
/// `mean_length`, `std_length`, `efficiency` and the three rates.
#[pyfunction]
fn metrics<'py>(py: Python<'py>, rewards: Vec<f64>, lengths: Vec<u32>, outcomes: Vec<String>) -> PyResult<Bound<'py, PyDict>> {
    if rewards.len() != lengths.len() || rewards.len() != outcomes.len() {
        return Err(PyValueError::new_err(format!(
            "rewards, lengths and outcomes must be as long as each other, found {}, {} and {}",
            rewards.len(),
            lengths.len(),
            outcomes.len()
        )));
    }
    let mut results = Vec::with_capacity(rewards.len());
    for (index, ((reward, length), o)) in rewards.into_iter().zip(lengths).zip(&outcomes).enumerate() {
        let outcome = [Outcome::Success, Outcome::Failure, Outcome::Truncated]
            .into_iter()
            .find(|x| x.name() == o)
            .ok_or_else(|| PyValueError::new_err(format!("outcome {index} is {o:?}; expected success, failure or truncated")))?;
        results.push(crate::eval::EpisodeResult { index, seed: 0, reward, length, outcome, left_world: None });
    }
    let m = serde_json::to_value(crate::eval::Metrics::of(&results)).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let d = PyDict::new(py);
    for (k, v) in m.as_object().into_iter().flatten() {
        match v.as_u64() {
            Some(n) if v.is_u64() => d.set_item(k, n)?,
            _ => d.set_item(k, v.as_f64().unwrap_or(f64::NAN))?,
        }
    }
    Ok(d)
}

// ---------------------------------------------------------------- distributed evaluation
//
// The pieces `bge.ray` runs on a cluster, each the engine's own code: the level and the
// model travel as text and bytes (no shared file system), a task evaluates a slice of the
// episode indices with `bge eval`'s evaluator, and the driver builds the report from the
// merged results with `bge eval`'s report code.

/// A level from its RON text (`level_file` names it in messages) with `--set` overrides.
fn level_from_text(text: &str, level_file: &str, sets: &[String]) -> PyResult<Level> {
    let path = std::path::Path::new(level_file);
    let level = Level::parse(text, path).map_err(|e| PyValueError::new_err(e.to_string()))?;
    level.with_sets(path, sets).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// A policy resolved against the level as `bge eval` resolves it: `model` holds a model's
/// bytes (read on the driver), `policy` its path as the user gave it.
fn resolve_for_eval(
    level: &Level,
    policy: &str,
    model: Option<&[u8]>,
    sample: bool,
    epsilon: Option<f32>,
    any_level: bool,
) -> PyResult<(crate::policy::PolicySpec, crate::policy::LoadedPolicy, Vec<String>)> {
    use crate::policy::{PolicySpec, Selection};
    let selection = Selection::from_flags(sample, epsilon).map_err(PyValueError::new_err)?;
    let spec = PolicySpec::parse(policy, selection);
    let name = (!any_level).then_some(level.name.as_str());
    let err = |e: crate::policy::PolicyError| PyValueError::new_err(format!("evaluating {}: {e}", spec.label()));
    let (loaded, warnings) = match (&spec, model) {
        (PolicySpec::Onnx { .. }, Some(bytes)) => spec.resolve_bytes(bytes.to_vec(), &level.config, name).map_err(err)?,
        _ => spec.resolve(&level.config, name).map_err(err)?,
    };
    Ok((spec, loaded, warnings))
}

/// The agents `bge eval --policy P… [--no-baseline]` evaluates, in its order: the policies
/// given, then the expert and the random baseline unless `no_baseline`.
#[pyfunction]
#[pyo3(signature = (policies, no_baseline=false))]
fn eval_agents(policies: Vec<String>, no_baseline: bool) -> Vec<(String, String)> {
    crate::policy::PolicySpec::agents(&policies, crate::policy::Selection::Greedy, no_baseline)
        .iter()
        .map(|s| {
            let text = match s {
                crate::policy::PolicySpec::Onnx { path, .. } => path.display().to_string(),
                other => other.label(),
            };
            (text, s.label())
        })
        .collect()
}

/// Checks a policy against a level as `bge eval` does before any episode runs: returns
/// `(label, policy, sha256, warnings, model)` (the report's name, identity and hash of the
/// agent, and the model file's bytes as they were read and checked, None for `random` and
/// `expert`); a bad level, override or model raises ValueError with the engine's message.
#[pyfunction]
#[pyo3(signature = (level_text, level_file, policy, model=None, sets=Vec::new(), sample=false, epsilon=None, any_level=false))]
#[allow(clippy::type_complexity)]
fn eval_check<'py>(
    py: Python<'py>,
    level_text: &str,
    level_file: &str,
    policy: &str,
    model: Option<Vec<u8>>,
    sets: Vec<String>,
    sample: bool,
    epsilon: Option<f32>,
    any_level: bool,
) -> PyResult<(String, String, Option<String>, Vec<String>, Option<Bound<'py, PyBytes>>)> {
    let level = level_from_text(level_text, level_file, &sets)?;
    let (spec, loaded, warnings) = resolve_for_eval(&level, policy, model.as_deref(), sample, epsilon, any_level)?;
    let (identity, sha) = loaded.identity();
    let bytes = loaded.model_bytes().map(|b| PyBytes::new(py, b));
    Ok((spec.label(), identity, sha, warnings, bytes))
}

/// Evaluates episodes `first .. first + episodes` of a `bge eval --seed SEED` run of one
/// policy, with the engine's evaluator (`jobs` threads, `batch` environments each; the
/// GIL is released): the episodes' results as JSON (a list in index order, `bge eval
/// --json`'s `episodes`), the same whatever the slicing. `record` writes them to an MCAP
/// file (`bge verify` and `bge replay` open it).
#[pyfunction]
#[pyo3(signature = (level_text, level_file, policy, first, episodes, seed, model=None, sets=Vec::new(), jobs=1, batch=None, curriculum_final=true, sample=false, epsilon=None, any_level=false, record=None))]
fn eval_episodes(
    py: Python<'_>,
    level_text: &str,
    level_file: &str,
    policy: &str,
    first: usize,
    episodes: usize,
    seed: u64,
    model: Option<Vec<u8>>,
    sets: Vec<String>,
    jobs: usize,
    batch: Option<usize>,
    curriculum_final: bool,
    sample: bool,
    epsilon: Option<f32>,
    any_level: bool,
    record: Option<std::path::PathBuf>,
) -> PyResult<String> {
    let level = level_from_text(level_text, level_file, &sets)?;
    let (spec, loaded, _warnings) = resolve_for_eval(&level, policy, model.as_deref(), sample, epsilon, any_level)?;
    let opts =
        crate::eval::EvalOptions { episodes, seed, jobs: jobs.max(1), batch: batch.unwrap_or(spec.default_batch()), curriculum_final, record_offset: 0, first };
    let label = spec.label();
    let results = py.detach(|| -> Result<Vec<crate::eval::EpisodeResult>, String> {
        let recorder = match &record {
            Some(p) => Some(std::sync::Mutex::new(crate::record::Recorder::create(p).map_err(|e| e.to_string())?)),
            None => None,
        };
        let sinks = crate::eval::EvalSinks { recorder: recorder.as_ref(), stop: None, live: None };
        let res = crate::eval::evaluate_with(&level, &loaded, &opts, &|_| {}, sinks).map_err(|e| format!("evaluating {label}: {e}"))?;
        if let Some(r) = recorder {
            r.into_inner().unwrap_or_else(|p| p.into_inner()).finish().map_err(|e| e.to_string())?;
        }
        Ok(res)
    });
    let results = results.map_err(PyRuntimeError::new_err)?;
    serde_json::to_string(&results).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// The report `bge eval` prints and writes, from each agent's merged episodes: `agents` is
/// a list of `(label, policy, sha256, episodes_json)` in column order, `episodes_json`
/// the (concatenated) results of `eval_episodes`. Returns `(text, json, csv)`: the header
/// and table as printed, the `--json` report and the `--csv` rows.
#[pyfunction]
#[pyo3(signature = (level_text, level_file, seed, episodes, agents, sets=Vec::new(), curriculum_final=true))]
fn eval_report(
    level_text: &str,
    level_file: &str,
    seed: u64,
    episodes: usize,
    agents: Vec<(String, String, Option<String>, String)>,
    sets: Vec<String>,
    curriculum_final: bool,
) -> PyResult<(String, String, String)> {
    use crate::eval::report::{AgentReport, Report, curriculum_stage};
    let level = level_from_text(level_text, level_file, &sets)?;
    let mut cols = Vec::with_capacity(agents.len());
    for (label, policy, sha, json) in agents {
        let eps: Vec<crate::eval::EpisodeResult> = serde_json::from_str(&json).map_err(|e| PyValueError::new_err(format!("{label}: episodes: {e}")))?;
        cols.push(AgentReport::new(label, policy, sha, eps));
    }
    let report = Report {
        level: level.name.clone(),
        level_file: level_file.to_string(),
        seed,
        episodes,
        config: level.config.clone(),
        curriculum_stage: curriculum_stage(&level, curriculum_final).into(),
        agents: cols,
    };
    let json = report.to_json().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let csv = report.to_csv().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok((report.header() + &report.table(), json, String::from_utf8_lossy(&csv).into_owned()))
}

/// The plan of `bge suite --policy P… [--quick] [--only NAME…] [--levels DIR]`, made by the
/// suite's own code (the protocol of `levels/suite.json`, every level read and every policy
/// checked against it): `(plan, level_texts, models)`, the plan as JSON (hand it back to
/// `suite_report`), each row's level text as read, and each agent's `(policy, model bytes)`
/// (None for `random`, `expert` and a model that fits no level). A level that cannot be read
/// or an unknown `--only` raises ValueError.
#[pyfunction]
#[pyo3(signature = (policies, quick=false, only=Vec::new(), levels=std::path::PathBuf::from("levels")))]
#[allow(clippy::type_complexity)]
fn suite_plan<'py>(
    py: Python<'py>,
    policies: Vec<String>,
    quick: bool,
    only: Vec<String>,
    levels: std::path::PathBuf,
) -> PyResult<(String, Vec<String>, Vec<(String, Option<Bound<'py, PyBytes>>)>)> {
    use crate::cli::suite::{PlannedCell, plan, suite};
    let def = suite().map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    let planned = plan(&def, &policies, quick, &only, &levels).map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    let json = serde_json::to_string(&planned.plan).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let mut models = Vec::with_capacity(planned.plan.agents.len());
    for k in 0..planned.plan.agents.len() {
        let policy = planned.plan.rows.iter().find_map(|r| match &r.cells[k] {
            PlannedCell::Play { policy, .. } => Some(policy.clone()),
            PlannedCell::DoesNotFit { .. } => None,
        });
        let bytes = planned.policies.iter().find_map(|row| row[k].as_ref().and_then(|l| l.model_bytes()));
        models.push((policy.unwrap_or_default(), bytes.map(|b| PyBytes::new(py, b))));
    }
    Ok((json, planned.level_texts, models))
}

/// The suite's report from a plan (`suite_plan`'s JSON) and each cell's episodes:
/// `results[row][agent]` is the JSON of a played cell's results (the concatenated lists of
/// `eval_episodes`, any order) or None for a cell that does not fit. Returns `(text, json)`,
/// what `bge suite` prints and its `--json`; `report_dir` writes `--report DIR` (report.md,
/// report.json and the charts) as `bge suite` does.
#[pyfunction]
#[pyo3(signature = (plan, results, report_dir=None))]
fn suite_report(plan: &str, results: Vec<Vec<Option<String>>>, report_dir: Option<std::path::PathBuf>) -> PyResult<(String, String)> {
    let plan: crate::cli::suite::SuitePlan = serde_json::from_str(plan).map_err(|e| PyValueError::new_err(format!("the suite plan: {e}")))?;
    let mut parsed = Vec::with_capacity(results.len());
    for (r, row) in results.into_iter().enumerate() {
        let mut cells = Vec::with_capacity(row.len());
        for (k, cell) in row.into_iter().enumerate() {
            cells.push(match cell {
                Some(js) => Some(
                    serde_json::from_str::<Vec<crate::eval::EpisodeResult>>(&js)
                        .map_err(|e| PyValueError::new_err(format!("results of row {r}, agent {k}: {e}")))?,
                ),
                None => None,
            });
        }
        parsed.push(cells);
    }
    let report = plan.report(parsed).map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    if let Some(dir) = report_dir {
        report.write_dir(&dir).map_err(|e| PyRuntimeError::new_err(format!("{e:#}")))?;
    }
    let json = report.to_json().map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok((report.text(), json))
}

#[pymodule]
fn _bge(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(episode_seed, m)?)?;
    m.add_function(wrap_pyfunction!(suite_test_seed, m)?)?;
    m.add_function(wrap_pyfunction!(metrics, m)?)?;
    m.add_function(wrap_pyfunction!(eval_agents, m)?)?;
    m.add_function(wrap_pyfunction!(eval_check, m)?)?;
    m.add_function(wrap_pyfunction!(eval_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(eval_report, m)?)?;
    m.add_function(wrap_pyfunction!(suite_plan, m)?)?;
    m.add_function(wrap_pyfunction!(suite_report, m)?)?;
    m.add_class::<NativeEnv>()?;
    m.add_class::<NativeVectorEnv>()?;
    m.add_class::<PyRecording>()?;
    m.add_class::<PySimState>()?;
    m.add_function(wrap_pyfunction!(state_layout, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // The facts Python must not restate: the action count, the physics rate (frames per
    // second = PHYSICS_HZ / agent_act_repeat) and SPEC §7's defaults (the episode length).
    m.add("ACTIONS", crate::sim::Action::ALL.len())?;
    m.add("PHYSICS_HZ", (1.0 / f64::from(crate::DT)).round())?;
    let defaults = crate::config::EnvConfig::default();
    m.add("DEFAULT_MAX_TIMESTEPS", defaults.max_timesteps)?;
    m.add("DEFAULT_ACT_REPEAT", defaults.agent_act_repeat)?;
    Ok(())
}
