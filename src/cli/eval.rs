//! `bge eval LEVEL --policy P… --episodes N --seed S --jobs J`: the SPEC §9 table.

use crate::eval::EvalOptions;
use crate::eval::report::{AgentReport, Report};
use crate::policy::{PolicySpec, Selection};
use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The level file.
    pub level: PathBuf,
    /// A policy: `random`, `expert` (the privileged controller) or a model `.onnx`; repeat
    /// for one column per agent. The expert and the random baseline are added as the last
    /// columns unless given (or `--no-baseline`).
    #[arg(long, default_value = "random")]
    pub policy: Vec<String>,
    /// Episodes per agent.
    #[arg(long, default_value_t = 100, value_parser = crate::limits::count(crate::limits::MAX_EPISODES))]
    pub episodes: usize,
    /// The run's seed; episode i is seeded from it and i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::limits::count(crate::limits::MAX_JOBS))]
    pub jobs: Option<usize>,
    /// Environments per worker stepped together (one policy call per step for all).
    /// Default: 8 for a model (inference is cheaper per observation in batches), 1 for
    /// `random` (one env per worker steps about 15% faster). Results do not depend on it.
    #[arg(long, value_parser = crate::limits::count(crate::limits::MAX_BATCH))]
    pub batch: Option<usize>,
    /// Draw actions from softmax(logits) instead of argmax.
    #[arg(long)]
    pub sample: bool,
    /// ε-greedy: a random action with probability E.
    #[arg(long, value_name = "E")]
    pub epsilon: Option<f32>,
    /// Evaluate a curriculum level from its first stage (default: its final stage).
    #[arg(long)]
    pub curriculum_start: bool,
    /// Accept a model whose bge.level names another level.
    #[arg(long)]
    pub any_level: bool,
    /// Leave out the expert and random reference columns.
    #[arg(long)]
    pub no_baseline: bool,
    /// Write the results (metrics and every episode) as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write the metrics as CSV, one row per agent.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Record every episode to this MCAP file (Ctrl-C stops starting episodes and
    /// finishes the file).
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Serve a live view on ADDR (default 127.0.0.1:8765; port 0 picks a free one, printed
    /// on stderr) for Foxglove or Lichtblick (a "Foxglove WebSocket" connection): the
    /// channels and schemas of a recording, with the episodes of the first worker's first
    /// environment one after another. It never slows the workers: steps are skipped to keep
    /// to --live-rate, and a viewer that falls behind loses messages. The protocol has no
    /// authentication: an address other than loopback (e.g. 0.0.0.0:8765) lets anyone who
    /// can reach it watch.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// The live view's most steps per second (each step one message per channel); the
    /// newest step wins, the others are skipped.
    #[arg(long, value_name = "STEPS", default_value_t = crate::live::DEFAULT_RATE, requires = "live")]
    pub live_rate: f64,
    /// Config overrides, `key=value`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Set by Ctrl-C while recording: no new episode starts, the file is finished.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    // No output may overwrite an input or another output (checked before anything is read
    // or written, so a refused run changes no file).
    let mut inputs: Vec<(&str, &std::path::Path)> = vec![("the level", a.level.as_path())];
    inputs.extend(a.policy.iter().filter(|p| !matches!(p.as_str(), "random" | "expert")).map(|p| ("the policy", std::path::Path::new(p))));
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--json", &a.json), ("--csv", &a.csv), ("--record", &a.record)].into_iter().filter_map(|(w, p)| Some((w, p.as_deref()?))).collect();
    crate::util::check_distinct_outputs(&inputs, &outputs).map_err(anyhow::Error::msg)?;
    for p in [&a.json, &a.csv].into_iter().flatten() {
        crate::util::check_output(p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    let level = super::load_level(&a.level, &a.set)?;
    let selection = Selection::from_flags(a.sample, a.epsilon).map_err(anyhow::Error::msg)?;
    let specs = PolicySpec::agents(&a.policy, selection, a.no_baseline);
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let mut opts = EvalOptions { episodes: a.episodes, seed: a.seed, jobs, batch: 1, curriculum_final: !a.curriculum_start, record_offset: 0, first: 0 };
    let recorder = match &a.record {
        Some(p) => {
            // Created with the first episode: a run that fails before it leaves an
            // existing file as it was.
            let r = crate::record::Recorder::create_deferred(p)?;
            // The handler is process-global: installed once, here in the binary's code path.
            ctrlc::set_handler(|| STOP.store(true, std::sync::atomic::Ordering::SeqCst))
                .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))?;
            Some(std::sync::Mutex::new(r))
        }
        None => None,
    };
    let live = a.live.as_deref().map(|addr| crate::live::serve(addr, a.live_rate).map(std::sync::Arc::new)).transpose()?;
    let sinks = crate::eval::EvalSinks { recorder: recorder.as_ref(), stop: recorder.as_ref().map(|_| &STOP), live: live.as_ref() };
    let bar = ProgressBar::new((a.episodes * specs.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len} episodes ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    // Every policy read, hashed and checked once, before any episode runs: a bad model fails
    // at once, and every worker builds its session from these bytes.
    let mut loaded = Vec::with_capacity(specs.len());
    for spec in &specs {
        let (l, warnings) =
            spec.resolve(&level.config, (!a.any_level).then_some(level.name.as_str())).with_context(|| format!("evaluating {}", spec.label()))?;
        for w in warnings {
            bar.suspend(|| eprintln!("warning: {}", crate::util::printable(&w)));
        }
        loaded.push(l);
    }
    let mut agents = Vec::new();
    for (k, spec) in specs.iter().enumerate() {
        bar.set_message(spec.label());
        opts.record_offset = (k * a.episodes) as u64;
        opts.batch = a.batch.unwrap_or(spec.default_batch());
        let loaded = &loaded[k];
        let res = crate::eval::evaluate_with(&level, loaded, &opts, &|_r| bar.inc(1), sinks);
        let results = res.with_context(|| format!("evaluating {}", spec.label()))?;
        let (policy, sha256) = loaded.identity();
        agents.push(AgentReport::new(spec.label(), policy, sha256, results));
    }
    bar.finish_and_clear();
    if let Some(server) = &live {
        server.shutdown(std::time::Duration::from_secs(1));
    }
    let interrupted = STOP.load(std::sync::atomic::Ordering::SeqCst);
    if let Some(r) = recorder {
        let mut r = r.into_inner().unwrap_or_else(|p| p.into_inner());
        r.finish()?;
        let note = if interrupted { " (interrupted)" } else { "" };
        if r.created() {
            eprintln!("recorded {} episodes to {}{note}", r.episodes(), r.path().display());
        } else {
            eprintln!("recorded no episode: {} was not written{note}", r.path().display());
        }
    }
    let stage = crate::eval::report::curriculum_stage(&level, !a.curriculum_start);
    let report = Report {
        level: level.name.clone(),
        level_file: a.level.display().to_string(),
        seed: a.seed,
        episodes: a.episodes,
        config: level.config.clone(),
        curriculum_stage: stage.into(),
        agents,
    };
    print!("{}{}", report.header(), report.table());
    if let Some(p) = &a.json {
        crate::util::write_atomic(p, report.to_json()?.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.csv {
        crate::util::write_atomic(p, &report.to_csv()?).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(if interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}
