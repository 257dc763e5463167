//! `bge suite --policy P…`: the benchmark protocol. Every policy, the expert and random
//! play the published experiments and BGE's own harder cases (`levels/suite.json`) on the
//! protocol's test seed, with 95% intervals, beside the published success rates.

use crate::eval::EvalOptions;
use crate::eval::report::AgentReport;
use crate::policy::{PolicySpec, Selection};
use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::process::ExitCode;

/// The protocol: `levels/suite.json`, built into the binary (one source of truth: the
/// Python side reads the same file's test seed through the binding).
pub const SUITE_JSON: &str = include_str!("../../levels/suite.json");

/// The suite's definition.
#[derive(Debug, Clone, Deserialize)]
pub struct SuiteDef {
    /// What the file is.
    pub about: String,
    /// The run seed of every cell: no training, tuning or selection tool uses it.
    pub test_seed: u64,
    /// Episodes per cell in the protocol.
    pub episodes: usize,
    /// Episodes per cell with `--quick`.
    pub quick_episodes: usize,
    /// Where the published numbers come from.
    pub published_source: String,
    /// The rows.
    pub experiments: Vec<Experiment>,
}

/// One row: a level (with overrides) and the published results on it.
#[derive(Debug, Clone, Deserialize)]
pub struct Experiment {
    /// The row's name.
    pub name: String,
    /// The level file, under `--levels`.
    pub level: String,
    /// Config overrides, `key=value`.
    #[serde(default)]
    pub set: Vec<String>,
    /// What it tests.
    pub what: String,
    /// Published success rates.
    #[serde(default)]
    pub published: Vec<Published>,
}

/// A published success rate.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct Published {
    /// The agent (`best` where the source gives no algorithm).
    pub agent: String,
    /// Its success rate.
    pub success: f64,
}

/// The protocol, parsed.
pub fn suite() -> anyhow::Result<SuiteDef> {
    serde_json::from_str(SUITE_JSON).context("levels/suite.json (built in)")
}

#[derive(Debug, Args)]
pub struct SuiteArgs {
    /// A policy (`random`, `expert` or a model `.onnx`); repeat for more columns. The expert
    /// and random are added as reference columns.
    #[arg(long, required = true)]
    pub policy: Vec<String>,
    /// A smaller run (the file's quick_episodes per cell): its table says it is not the protocol.
    #[arg(long)]
    pub quick: bool,
    /// Only the experiment of this name (repeatable; case does not matter); the table says
    /// it is not the protocol.
    #[arg(long, value_name = "TEXT")]
    pub only: Vec<String>,
    /// The folder holding the suite's level files.
    #[arg(long, default_value = "levels")]
    pub levels: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::limits::count(crate::limits::MAX_JOBS))]
    pub jobs: Option<usize>,
    /// Write the results as JSON (every cell's metrics, interval and episodes).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write a report folder: report.md (the tables) and report.json.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
}

/// The Wilson score interval at 95% for `k` successes in `n` trials.
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.959_963_984_540_054, n as f64, k as f64 / n as f64);
    let z2 = z * z;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = z / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// One cell: an agent on an experiment.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum Cell {
    /// Played.
    Played {
        /// The evaluation, as `bge eval --json` gives it.
        report: AgentReport,
        /// 95% Wilson interval of the success rate.
        interval: (f64, f64),
    },
    /// The policy's contract does not fit the experiment's level.
    DoesNotFit {
        /// Why.
        reason: String,
    },
}

/// One row of results.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The experiment's name.
    pub name: String,
    /// What it tests.
    pub what: String,
    /// The level file and overrides.
    pub level: String,
    /// The overrides.
    pub set: Vec<String>,
    /// Published success rates.
    pub published: Vec<Published>,
    /// One cell per agent, in the order of `agents`.
    pub cells: Vec<Cell>,
}

/// The whole run.
#[derive(Debug, Clone, Serialize)]
pub struct SuiteReport {
    /// Whether this is the protocol (false for `--quick` or `--only`).
    pub protocol: bool,
    /// The test seed.
    pub seed: u64,
    /// Episodes per cell.
    pub episodes: usize,
    /// The agents' column names.
    pub agents: Vec<String>,
    /// Where the published numbers come from.
    pub published_source: String,
    /// The rows.
    pub rows: Vec<Row>,
}

impl SuiteReport {
    /// The line above the table.
    pub fn header(&self) -> String {
        let kind = if self.protocol { "the protocol".to_string() } else { "NOT the protocol (--quick or --only): a smaller run".to_string() };
        format!("bge suite: {} episodes per cell, test seed {}: {kind}; success rate [95% Wilson interval]\n\n", self.episodes, self.seed)
    }

    /// The success table: one row per experiment, the published best, one column per agent.
    pub fn table(&self) -> String {
        let mut s = String::from("| experiment | published |");
        for a in &self.agents {
            s += &format!(" {} |", crate::util::printable(a));
        }
        s += "\n|---|---|";
        s += &"---|".repeat(self.agents.len());
        s += "\n";
        for r in &self.rows {
            let published = if r.published.is_empty() {
                "—".to_string()
            } else {
                r.published.iter().map(|p| if p.agent == "best" { format!("{:.2}", p.success) } else { format!("{} {:.2}", p.agent, p.success) }).collect::<Vec<_>>().join(", ")
            };
            s += &format!("| {} | {published} |", r.name);
            for c in &r.cells {
                s += &match c {
                    Cell::Played { report, interval } => format!(" {:.2} [{:.2}, {:.2}] |", report.metrics.success_rate, interval.0, interval.1),
                    Cell::DoesNotFit { .. } => " does not fit |".to_string(),
                };
            }
            s += "\n";
        }
        s
    }

    /// The notes under the table: the cells that were not played, and why.
    pub fn notes(&self) -> String {
        let mut s = String::new();
        for r in &self.rows {
            for (a, c) in self.agents.iter().zip(&r.cells) {
                if let Cell::DoesNotFit { reason } = c {
                    s += &format!("- {} on {}: does not fit: {}\n", crate::util::printable(a), r.name, crate::util::printable(reason));
                }
            }
        }
        s
    }

    /// The outcome mix per cell (success / failure / truncation) and mean length.
    pub fn outcomes(&self) -> String {
        let mut s = String::from("| experiment | agent | success | failure | truncation | mean length |\n|---|---|---|---|---|---|\n");
        for r in &self.rows {
            for (a, c) in self.agents.iter().zip(&r.cells) {
                if let Cell::Played { report, .. } = c {
                    let m = &report.metrics;
                    s += &format!(
                        "| {} | {} | {:.3} | {:.3} | {:.3} | {:.1} |\n",
                        r.name,
                        crate::util::printable(a),
                        m.success_rate,
                        m.failure_rate,
                        m.truncation_rate,
                        m.mean_length
                    );
                }
            }
        }
        s
    }
}

pub fn run(a: SuiteArgs) -> anyhow::Result<ExitCode> {
    let def = suite()?;
    let outputs: Vec<(&str, &std::path::Path)> = [("--json", &a.json), ("--report", &a.report)].into_iter().filter_map(|(w, p)| Some((w, p.as_deref()?))).collect();
    let inputs: Vec<(&str, &std::path::Path)> =
        a.policy.iter().filter(|p| !matches!(p.as_str(), "random" | "expert")).map(|p| ("the policy", std::path::Path::new(p))).collect();
    crate::util::check_distinct_outputs(&inputs, &outputs).map_err(anyhow::Error::msg)?;
    if let Some(p) = &a.json {
        crate::util::check_output(p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    let experiments: Vec<&Experiment> = def.experiments.iter().filter(|e| a.only.is_empty() || a.only.iter().any(|o| e.name.eq_ignore_ascii_case(o))).collect();
    if experiments.is_empty() {
        anyhow::bail!("--only {:?} matches no experiment of the suite (its experiments: {})", a.only, def.experiments.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(", "));
    }
    let episodes = if a.quick { def.quick_episodes } else { def.episodes };
    let specs = PolicySpec::agents(&a.policy, Selection::Greedy, false);
    let agents: Vec<String> = specs.iter().map(|s| s.label()).collect();
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    // Every level read and checked before any episode runs.
    let mut levels = Vec::with_capacity(experiments.len());
    for e in &experiments {
        let path = a.levels.join(&e.level);
        levels.push(super::load_level(&path, &e.set).with_context(|| format!("experiment {}", e.name))?);
    }
    let bar = ProgressBar::new((episodes * specs.len() * experiments.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len} episodes ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut rows = Vec::with_capacity(experiments.len());
    for (e, level) in experiments.iter().zip(&levels) {
        let mut cells = Vec::with_capacity(specs.len());
        for spec in &specs {
            // The contract is checked against this level's config; the model's own level
            // name is not required to match (a policy runs wherever its contract fits).
            let loaded = match spec.resolve(&level.config, None) {
                Ok((l, _warnings)) => l,
                Err(err) => {
                    bar.inc(episodes as u64);
                    cells.push(Cell::DoesNotFit { reason: err.to_string() });
                    continue;
                }
            };
            bar.set_message(format!("{} on {}", spec.label(), e.name));
            let opts = EvalOptions { episodes, seed: def.test_seed, jobs, batch: spec.default_batch(), curriculum_final: true, record_offset: 0, first: 0 };
            let results = crate::eval::evaluate(level, &loaded, &opts, &|_r| bar.inc(1)).with_context(|| format!("{} on {}", spec.label(), e.name))?;
            let (policy, sha256) = loaded.identity();
            let report = AgentReport::new(spec.label(), policy, sha256, results);
            let wins = report.episodes.iter().filter(|r| r.outcome == crate::sim::Outcome::Success).count();
            let interval = wilson(wins, report.episodes.len());
            cells.push(Cell::Played { report, interval });
        }
        let level_text = if e.set.is_empty() { e.level.clone() } else { format!("{} --set {}", e.level, e.set.join(" --set ")) };
        rows.push(Row { name: e.name.clone(), what: e.what.clone(), level: level_text, set: e.set.clone(), published: e.published.clone(), cells });
    }
    bar.finish_and_clear();
    let report = SuiteReport { protocol: !a.quick && a.only.is_empty(), seed: def.test_seed, episodes, agents, published_source: def.published_source.clone(), rows };
    print!("{}{}", report.header(), report.table());
    let notes = report.notes();
    if !notes.is_empty() {
        print!("\n{notes}");
    }
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(p) = &a.json {
        crate::util::write_atomic(p, json.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(dir) = &a.report {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut md = format!("# bge suite\n\n{}{}", report.header(), report.table());
        if !notes.is_empty() {
            md += &format!("\n{notes}");
        }
        md += &format!("\nPublished: {}.\n\n## Experiments\n\n| experiment | level | what |\n|---|---|---|\n", report.published_source);
        for r in &report.rows {
            md += &format!("| {} | `{}` | {} |\n", r.name, r.level, r.what);
        }
        md += &format!("\n## Outcomes\n\n{}", report.outcomes());
        for (name, bytes) in [("report.md", md.as_bytes()), ("report.json", json.as_bytes())] {
            let p = dir.join(name);
            crate::util::write_atomic(&p, bytes).with_context(|| format!("writing {}", p.display()))?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_protocol_parses_and_its_interval_is_within_a_twentieth() {
        let d = suite().unwrap();
        assert!(d.experiments.len() >= 7);
        // The widest interval (p = ½) at the protocol's episode count is at most ±0.05.
        let (lo, hi) = wilson(d.episodes / 2, d.episodes);
        assert!(hi - lo <= 0.1, "{lo} {hi}");
    }

    #[test]
    fn wilson_matches_known_values() {
        // 50 of 100: [0.404, 0.596]; 0 of 10: [0, 0.278].
        let (lo, hi) = wilson(50, 100);
        assert!((lo - 0.4038).abs() < 1e-3 && (hi - 0.5962).abs() < 1e-3, "{lo} {hi}");
        let (lo, hi) = wilson(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 1e-3, "{hi}");
    }
}
