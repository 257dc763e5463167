//! `bge fuzz TARGET`: a mutation fuzzer for the inputs users hand to BGE (levels, `--set`
//! overrides, MCAP recordings, ONNX models), run in-process on stable Rust.
//!
//! Why hand-written: the coverage-guided fuzzers need a nightly toolchain (`cargo fuzz`)
//! or an AFL toolchain and its LLVM plugins, neither of which this project can require of
//! its users or its CI. What is ours is small: a seeded mutation loop over a committed
//! corpus (`tests/fuzz/TARGET/`), each input run under `catch_unwind`, every panic saved
//! with its input. Given the same seed and corpus a run is the same run, so a crash is
//! reproduced by its saved file (`--replay`).

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Target {
    /// Level files: RON parsing and validation.
    Level,
    /// `--set KEY=VALUE` overrides, one per line, applied to a level and validated.
    Set,
    /// MCAP recordings: reading, `bge verify`'s re-simulation, rendering the agent view.
    Mcap,
    /// ONNX models: metadata, the pre-backend graph check, and (for every
    /// `--backend-every`-th model that passes it) loading and one inference on the backend.
    Onnx,
}

impl Target {
    fn name(self) -> &'static str {
        match self {
            Target::Level => "level",
            Target::Set => "set",
            Target::Mcap => "mcap",
            Target::Onnx => "onnx",
        }
    }
}

#[derive(Debug, Args)]
pub struct FuzzArgs {
    /// What to fuzz.
    #[arg(value_enum)]
    pub target: Target,
    /// Inputs to run.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(1..=10_000_000_000))]
    pub execs: u64,
    /// The mutation seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The seed corpus (default: tests/fuzz/TARGET).
    #[arg(long)]
    pub corpus: Option<PathBuf>,
    /// Where inputs that panic are saved (default: fuzz-crashes/TARGET).
    #[arg(long)]
    pub crashes: Option<PathBuf>,
    /// ONNX: load and run every N-th model that passes the graph check on the backend
    /// (a backend load takes milliseconds; the check microseconds).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
    pub backend_every: u64,
    /// Run these files once each instead of fuzzing (a saved crash, say).
    #[arg(long, num_args = 1..)]
    pub replay: Vec<PathBuf>,
}

/// The largest mutated input, bytes (inputs only grow by insertion).
const MAX_INPUT: usize = 4 << 20;

/// Runs one input through a target; `Err` is a clean rejection, which is fine. Panics are
/// what the fuzzer looks for. `backend` is asked, for a model that passed the cheap checks,
/// whether this one also goes through the backend.
fn run_one(target: Target, bytes: &[u8], backend: &mut dyn FnMut(&[u8]) -> bool, scratch: &Path) -> Result<(), String> {
    let path = Path::new("fuzz-input");
    match target {
        Target::Level => {
            let text = String::from_utf8_lossy(bytes);
            let level = crate::level::Level::parse(&text, path).map_err(|e| e.to_string())?;
            // A valid level must also make an environment that resets.
            if level.config.clutter_items <= 12 && level.config.noops <= 200 {
                let mut env = crate::env::Env::new(level).map_err(|e| e.to_string())?;
                env.reset(Some(1)).map_err(|e| e.to_string())?;
                env.step(0).map_err(|e| e.to_string())?;
            }
            Ok(())
        }
        Target::Set => {
            // The CLI's own path for `--set` (each line one override).
            let sets: Vec<String> = String::from_utf8_lossy(bytes).lines().map(str::to_owned).collect();
            let level = crate::level::Level::parse(include_str!("../../levels/exp3.ron"), Path::new("exp3.ron")).map_err(|e| e.to_string())?;
            level.with_sets(Path::new("exp3.ron"), &sets).map(|_| ()).map_err(|e| e.to_string())
        }
        Target::Mcap => {
            let rec = crate::record::read::Recording::from_bytes(path, bytes).map_err(|e| e.to_string())?;
            let steps: usize = rec.episodes.iter().map(|e| e.steps.len()).sum();
            if steps <= 2_000 {
                let _ = crate::verify::resimulate(&rec).map_err(|e| format!("{e:#}"))?;
            }
            for ep in rec.episodes.iter().take(4) {
                super::record::render_all(ep).map_err(|e| e.to_string())?;
            }
            Ok(())
        }
        Target::Onnx => {
            let model = crate::policy::onnx_check::decode(path, bytes).map_err(|e| e.to_string())?;
            crate::policy::onnx::meta_of(path, &model).map_err(|e| e.to_string())?;
            crate::policy::onnx_check::check_model(path, &model).map_err(|e| e.to_string())?;
            if backend(bytes) {
                let file = scratch.join("model.onnx");
                std::fs::write(&file, bytes).map_err(|e| e.to_string())?;
                let mut p = crate::policy::OnnxPolicy::load(&file, crate::policy::Selection::Greedy).map_err(|e| e.to_string())?;
                let obs = vec![0u8; p.channels() * 84 * 84];
                p.infer(&[&obs]).map_err(|e| e.to_string())?;
            }
            Ok(())
        }
    }
}

/// One random edit: flips, interesting bytes, inserted or deleted or duplicated runs,
/// splices from another corpus entry, truncation.
fn mutate(rng: &mut ChaCha8Rng, data: &mut Vec<u8>, corpus: &[Vec<u8>]) {
    const INTERESTING: [u8; 10] = [0, 1, 0x7f, 0x80, 0xff, b'-', b'9', b'(', b')', b','];
    if data.is_empty() {
        data.push(rng.random());
        return;
    }
    let n = data.len();
    let at = rng.random_range(0..n);
    match rng.random_range(0..9) {
        0 => data[at] ^= 1 << rng.random_range(0..8),
        1 => data[at] = rng.random(),
        2 => data[at] = INTERESTING[rng.random_range(0..INTERESTING.len())],
        3 if n < MAX_INPUT => {
            let k = rng.random_range(1..=16);
            let bytes: Vec<u8> = (0..k).map(|_| rng.random()).collect();
            data.splice(at..at, bytes);
        }
        4 => {
            let end = (at + rng.random_range(1..=64)).min(n);
            data.drain(at..end);
        }
        5 if n < MAX_INPUT => {
            let end = (at + rng.random_range(1..=64)).min(n);
            let run = data[at..end].to_vec();
            let to = rng.random_range(0..=data.len());
            data.splice(to..to, run);
        }
        6 => {
            let other = &corpus[rng.random_range(0..corpus.len())];
            if !other.is_empty() {
                let from = rng.random_range(0..other.len());
                let end = (from + rng.random_range(1..=256)).min(other.len());
                let to = (at + (end - from)).min(n);
                data.splice(at..to, other[from..end].iter().copied());
            }
        }
        7 => data.truncate(at),
        _ => {
            // A little-endian integer field rewritten with an extreme value.
            let v: u64 = [0, 1, u64::MAX, u32::MAX as u64, 1 << 31, 1 << 40][rng.random_range(0..6)];
            let w = rng.random_range(1..=8).min(n - at);
            data[at..at + w].copy_from_slice(&v.to_le_bytes()[..w]);
        }
    }
}

fn load_corpus(dir: &Path) -> anyhow::Result<Vec<(PathBuf, Vec<u8>)>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading the corpus {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && !p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let bytes = crate::util::read_bounded(&f, MAX_INPUT as u64).with_context(|| format!("reading {}", f.display()))?;
        out.push((f, bytes));
    }
    if out.is_empty() {
        bail!("{}: the corpus is empty", dir.display());
    }
    Ok(out)
}

pub fn run(a: FuzzArgs) -> anyhow::Result<ExitCode> {
    let scratch = std::env::temp_dir().join(format!("bge-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).with_context(|| format!("creating {}", scratch.display()))?;
    // Panics are counted and saved, not printed (the hook keeps the last message).
    let last_panic = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let keep = last_panic.clone();
    std::panic::set_hook(Box::new(move |info| {
        *keep.lock().unwrap_or_else(|p| p.into_inner()) = info.to_string();
    }));
    let outcome = fuzz(&a, &scratch, &last_panic);
    let _ = std::panic::take_hook();
    let _ = std::fs::remove_dir_all(&scratch);
    outcome
}

fn fuzz(a: &FuzzArgs, scratch: &Path, last_panic: &std::sync::Mutex<String>) -> anyhow::Result<ExitCode> {
    let once = |bytes: &[u8], backend: &mut dyn FnMut(&[u8]) -> bool| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run_one(a.target, bytes, backend, scratch)))
    };
    if !a.replay.is_empty() {
        let mut panics = 0;
        for f in &a.replay {
            let bytes = crate::util::read_bounded(f, MAX_INPUT as u64).with_context(|| format!("reading {}", f.display()))?;
            match once(&bytes, &mut |_| true) {
                Ok(Ok(())) => println!("{}: accepted", f.display()),
                Ok(Err(e)) => println!("{}: rejected: {e}", f.display()),
                Err(_) => {
                    panics += 1;
                    println!("{}: PANIC: {}", f.display(), last_panic.lock().unwrap_or_else(|p| p.into_inner()));
                }
            }
        }
        return Ok(if panics == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) });
    }
    let dir = a.corpus.clone().unwrap_or_else(|| PathBuf::from("tests/fuzz").join(a.target.name()));
    let corpus = load_corpus(&dir)?;
    let seeds: Vec<Vec<u8>> = corpus.iter().map(|(_, b)| b.clone()).collect();
    let crashes = a.crashes.clone().unwrap_or_else(|| PathBuf::from("fuzz-crashes").join(a.target.name()));
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let (mut accepted, mut backend_runs, mut panics, mut unnamed) = (0u64, 0u64, 0u64, 0u64);
    let mut passed_check = 0u64;
    // A backend abort cannot be caught: the input it aborts on is kept on disk first.
    let pending = crashes.join("pending-backend-input");
    if a.target == Target::Onnx {
        std::fs::create_dir_all(&crashes).with_context(|| format!("creating {}", crashes.display()))?;
    }
    let t0 = Instant::now();
    // The corpus itself first, unmutated: every seed must run clean.
    for (f, bytes) in &corpus {
        if once(bytes, &mut |_| true).is_err() {
            bail!("{}: a corpus seed panics: {}", f.display(), last_panic.lock().unwrap_or_else(|p| p.into_inner()));
        }
    }
    for i in 0..a.execs {
        let mut data = seeds[rng.random_range(0..seeds.len())].clone();
        for _ in 0..rng.random_range(1..=8) {
            mutate(&mut rng, &mut data, &seeds);
        }
        // ONNX: the backend runs on a sample of the models that pass the cheap checks.
        let (mut backend, mut pending_error) = (false, None);
        let result = once(&data, &mut |model| {
            passed_check += 1;
            if !passed_check.is_multiple_of(a.backend_every) {
                return false;
            }
            match std::fs::write(&pending, model) {
                Ok(()) => backend = true,
                Err(e) => pending_error = Some(e),
            }
            backend
        });
        if let Some(e) = pending_error {
            return Err(e).with_context(|| format!("writing {}", pending.display()));
        }
        if backend {
            backend_runs += 1;
            let _ = std::fs::remove_file(&pending);
        }
        match result {
            Ok(Ok(())) => accepted += 1,
            // A rejection must say which file it is about (the `--set` target names the
            // override instead, which its caller prefixes).
            Ok(Err(e)) if a.target != Target::Set && !e.contains("fuzz-input") && !(backend && e.contains("model.onnx")) => {
                unnamed += 1;
                if unnamed <= 5 {
                    eprintln!("exec {i}: a rejection that names no file: {e}");
                }
            }
            Ok(Err(_)) => {}
            Err(_) => {
                panics += 1;
                std::fs::create_dir_all(&crashes).with_context(|| format!("creating {}", crashes.display()))?;
                let name = crashes.join(format!("crash-{}", &crate::util::sha256_hex(&data)[..16]));
                crate::util::write_atomic(&name, &data).with_context(|| format!("writing {}", name.display()))?;
                eprintln!("exec {i}: PANIC saved to {}: {}", name.display(), last_panic.lock().unwrap_or_else(|p| p.into_inner()));
            }
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "fuzz {}: {} execs in {secs:.1} s ({:.0}/s), seed {}, corpus {} ({} files): {accepted} accepted, {} rejected cleanly ({unnamed} naming no file), {panics} panics{}",
        a.target.name(),
        a.execs,
        a.execs as f64 / secs.max(1e-9),
        a.seed,
        dir.display(),
        corpus.len(),
        a.execs - accepted - panics,
        if a.target == Target::Onnx { format!("; {passed_check} passed the graph check, {backend_runs} loaded and run on the backend") } else { String::new() }
    );
    Ok(if panics == 0 && unnamed == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
