//! `bge eval LEVEL --policy P… --episodes N --seed S --jobs J`: the SPEC §9 table.

use crate::eval::{EpisodeResult, EvalOptions, Metrics};
use crate::policy::{PolicySpec, Selection};
use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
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
    /// Config overrides, `key=value`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Set by Ctrl-C while recording: no new episode starts, the file is finished.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

#[derive(Serialize)]
struct AgentReport {
    name: String,
    policy: String,
    sha256: Option<String>,
    metrics: Metrics,
    episodes: Vec<EpisodeResult>,
}

#[derive(Serialize)]
struct Report<'a> {
    level: String,
    level_file: String,
    seed: u64,
    episodes: usize,
    config: &'a crate::config::EnvConfig,
    curriculum_stage: &'static str,
    agents: Vec<AgentReport>,
}

/// The thesis-style table: one column per agent.
pub fn table(names: &[String], metrics: &[Metrics]) -> String {
    let rows: Vec<(&str, Box<dyn Fn(&Metrics) -> String>)> = vec![
        ("reward", Box::new(|m: &Metrics| format!("{:.2} ± {:.2}", m.mean_reward, m.std_reward))),
        ("length", Box::new(|m: &Metrics| format!("{:.1} ± {:.1}", m.mean_length, m.std_length))),
        ("efficiency", Box::new(|m: &Metrics| format!("{:.4}", m.efficiency))),
        ("success rate", Box::new(|m: &Metrics| format!("{:.2}", m.success_rate))),
        ("failure rate", Box::new(|m: &Metrics| format!("{:.2}", m.failure_rate))),
        ("truncation rate", Box::new(|m: &Metrics| format!("{:.2}", m.truncation_rate))),
    ];
    let mut out = String::new();
    out.push_str(&format!("| metric | {} |\n", names.join(" | ")));
    out.push_str(&format!("|---|{}\n", "---|".repeat(names.len())));
    for (label, f) in rows {
        let cells: Vec<String> = metrics.iter().map(&f).collect();
        out.push_str(&format!("| {label} | {} |\n", cells.join(" | ")));
    }
    out
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let level = super::load_level(&a.level, &a.set)?;
    let selection = match (a.sample, a.epsilon) {
        (true, Some(_)) => anyhow::bail!("--sample and --epsilon exclude each other"),
        (true, None) => Selection::Sample,
        (false, Some(e)) if (0.0..=1.0).contains(&e) => Selection::Epsilon(e),
        (false, Some(e)) => anyhow::bail!("--epsilon must lie in [0, 1], found {e}"),
        (false, None) => Selection::Greedy,
    };
    let mut specs: Vec<PolicySpec> = a.policy.iter().map(|p| PolicySpec::parse(p, selection)).collect();
    // The references every table carries: the privileged expert (the upper bound) and
    // the random baseline (SPEC §9).
    if !a.no_baseline {
        for r in [PolicySpec::Expert, PolicySpec::Random] {
            if !specs.contains(&r) {
                specs.push(r);
            }
        }
    }
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let mut opts = EvalOptions { episodes: a.episodes, seed: a.seed, jobs, batch: 1, curriculum_final: !a.curriculum_start, record_offset: 0 };
    let recorder = match &a.record {
        Some(p) => {
            let r = crate::record::Recorder::create(p)?;
            // The handler is process-global: installed once, here in the binary's code path.
            ctrlc::set_handler(|| STOP.store(true, std::sync::atomic::Ordering::SeqCst))
                .map_err(|e| anyhow::anyhow!("cannot install the Ctrl-C handler: {e}"))?;
            Some(std::sync::Mutex::new(r))
        }
        None => None,
    };
    let sinks = crate::eval::EvalSinks { recorder: recorder.as_ref(), stop: recorder.as_ref().map(|_| &STOP) };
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
        let (l, warnings) = spec.resolve(&level.config, (!a.any_level).then_some(level.name.as_str())).with_context(|| format!("evaluating {}", spec.label()))?;
        for w in warnings {
            bar.suspend(|| eprintln!("warning: {w}"));
        }
        loaded.push(l);
    }
    let mut agents = Vec::new();
    for (k, spec) in specs.iter().enumerate() {
        bar.set_message(spec.label());
        opts.record_offset = (k * a.episodes) as u64;
        opts.batch = a.batch.unwrap_or(if matches!(spec, PolicySpec::Onnx { .. }) { 8 } else { 1 });
        let loaded = &loaded[k];
        let res = crate::eval::evaluate_with(&level, loaded, &opts, &|_r| bar.inc(1), sinks);
        let results = res.with_context(|| format!("evaluating {}", spec.label()))?;
        let (policy, sha256) = loaded.identity();
        agents.push(AgentReport { name: spec.label(), policy, sha256, metrics: Metrics::of(&results), episodes: results });
    }
    bar.finish_and_clear();
    let interrupted = STOP.load(std::sync::atomic::Ordering::SeqCst);
    if let Some(r) = recorder {
        let mut r = r.into_inner().unwrap_or_else(|p| p.into_inner());
        r.finish()?;
        eprintln!("recorded {} episodes to {}{}", r.episodes(), r.path().display(), if interrupted { " (interrupted)" } else { "" });
    }
    let names: Vec<String> = agents.iter().map(|r| r.name.clone()).collect();
    let metrics: Vec<Metrics> = agents.iter().map(|r| r.metrics.clone()).collect();
    let stage = if level.curriculum.is_none() { "none" } else if a.curriculum_start { "first" } else { "final" };
    println!(
        "{} ({}): {} episodes per agent, seed {}, curriculum stage: {stage}\n",
        level.name,
        a.level.display(),
        a.episodes,
        a.seed
    );
    print!("{}", table(&names, &metrics));
    let report = Report {
        level: level.name.clone(),
        level_file: a.level.display().to_string(),
        seed: a.seed,
        episodes: a.episodes,
        config: &level.config,
        curriculum_stage: stage,
        agents,
    };
    if let Some(p) = &a.json {
        let text = serde_json::to_string_pretty(&report)?;
        crate::util::write_atomic(p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.csv {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record([
            "agent", "episodes", "mean_reward", "std_reward", "mean_length", "std_length", "efficiency", "success_rate", "failure_rate", "truncation_rate",
        ])?;
        for r in &report.agents {
            let m = &r.metrics;
            w.write_record([
                r.name.clone(),
                m.episodes.to_string(),
                m.mean_reward.to_string(),
                m.std_reward.to_string(),
                m.mean_length.to_string(),
                m.std_length.to_string(),
                m.efficiency.to_string(),
                m.success_rate.to_string(),
                m.failure_rate.to_string(),
                m.truncation_rate.to_string(),
            ])?;
        }
        let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("csv: {e}"))?;
        crate::util::write_atomic(p, &bytes).with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(if interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}
