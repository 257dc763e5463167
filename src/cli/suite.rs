//! `bge suite --policy P…`: the benchmark protocol. Every policy, the expert and random
//! play the published experiments and BGE's own harder cases (`levels/suite.json`) on the
//! protocol's test seed, with 95% intervals, beside the published success rates.

use crate::body::BodyId;
use crate::eval::report::AgentReport;
use crate::eval::{EpisodeResult, EvalOptions};
use crate::policy::{LoadedPolicy, PolicySpec, Selection};
use crate::sim::Outcome;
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
    /// Write a report folder: report.md (the tables), report.json and the charts
    /// (success.svg, lengths.svg, outcomes.svg).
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

/// How an episode ended, finer than [`Outcome`]: a failure says which body left the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The goal reached the target.
    Success,
    /// The goal object left the world.
    GoalOut,
    /// A clutter item left the world.
    ClutterOut,
    /// The gripper left the world.
    GripperOut,
    /// A failure whose result does not say which body left (never from the evaluator: a
    /// failure is a body leaving; kept so that results read from JSON are counted honestly).
    OtherFailure,
    /// `max_timesteps` passed.
    Truncation,
}

impl Ending {
    /// Every kind, in the order of the tables and charts.
    pub const ALL: [Ending; 6] = [Ending::Success, Ending::GoalOut, Ending::ClutterOut, Ending::GripperOut, Ending::OtherFailure, Ending::Truncation];

    /// The kind of one episode's end.
    pub fn of(r: &EpisodeResult) -> Ending {
        match (r.outcome, r.left_world) {
            (Outcome::Success, _) => Ending::Success,
            (Outcome::Truncated, _) => Ending::Truncation,
            (Outcome::Failure, Some(BodyId::Goal)) => Ending::GoalOut,
            (Outcome::Failure, Some(BodyId::Clutter(_))) => Ending::ClutterOut,
            (Outcome::Failure, Some(BodyId::Gripper)) => Ending::GripperOut,
            (Outcome::Failure, Some(BodyId::Target) | None) => Ending::OtherFailure,
        }
    }

    /// Its name in tables and legends.
    pub fn name(self) -> &'static str {
        match self {
            Ending::Success => "success",
            Ending::GoalOut => "goal out",
            Ending::ClutterOut => "clutter out",
            Ending::GripperOut => "gripper out",
            Ending::OtherFailure => "other failure",
            Ending::Truncation => "truncation",
        }
    }

    /// The share of `episodes` that ended this way.
    pub fn share(self, episodes: &[EpisodeResult]) -> f64 {
        if episodes.is_empty() {
            return 0.0;
        }
        episodes.iter().filter(|r| Ending::of(r) == self).count() as f64 / episodes.len() as f64
    }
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
    /// The test seed (in JSON its decimal string: [`crate::record::u64_text`]).
    #[serde(with = "crate::record::u64_text")]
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

/// A cell before it is played: the policy fits the experiment's level (checked against
/// its config, as `bge eval --any-level` checks it), or it does not, and why.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum PlannedCell {
    /// To be played: the policy as given (`random`, `expert` or a model path), and what
    /// the report names it by (the model's path and the sha256 of the bytes checked).
    Play {
        /// The policy as given.
        policy: String,
        /// `random`, `expert` or the model's path.
        identity: String,
        /// The model file's sha256.
        sha256: Option<String>,
    },
    /// Not played.
    DoesNotFit {
        /// Why.
        reason: String,
    },
}

/// A row before it is played.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlannedRow {
    /// The experiment's name.
    pub name: String,
    /// What it tests.
    pub what: String,
    /// The level file as the protocol names it (`exp2.ron`).
    pub level: String,
    /// The path it was read from (`levels/exp2.ron`).
    pub level_file: String,
    /// The overrides.
    pub set: Vec<String>,
    /// Published success rates.
    pub published: Vec<Published>,
    /// One cell per agent.
    pub cells: Vec<PlannedCell>,
}

/// What a suite run will play: the experiments selected, the agents, and which cells fit.
/// `bge suite` plays it on this machine's cores; `python -m bge.ray suite` gets it (as
/// JSON, through the binding), plays its cells on a cluster, and hands it back with the
/// results to [`SuitePlan::report`]: one table code for both.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SuitePlan {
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
    pub rows: Vec<PlannedRow>,
}

/// A plan with what playing it needs: each row's level text and parsed level (overrides
/// applied), and each fitting cell's resolved policy.
pub struct Planned {
    /// The plan.
    pub plan: SuitePlan,
    /// The agents, in column order.
    pub specs: Vec<PolicySpec>,
    /// Each row's level file text, as read.
    pub level_texts: Vec<String>,
    /// Each row's level.
    pub levels: Vec<crate::level::Level>,
    /// Per row, per agent: the resolved policy of a cell that fits.
    pub policies: Vec<Vec<Option<LoadedPolicy>>>,
}

/// Plans a run: selects the experiments (`only`: names, case ignored; empty: all), reads
/// and checks every level under `levels_dir`, and checks every policy against every level
/// before any episode runs. A policy whose contract does not fit a level is a
/// `does_not_fit` cell; a level that cannot be read is an error.
pub fn plan(def: &SuiteDef, policies: &[String], quick: bool, only: &[String], levels_dir: &std::path::Path) -> anyhow::Result<Planned> {
    let experiments: Vec<&Experiment> = def.experiments.iter().filter(|e| only.is_empty() || only.iter().any(|o| e.name.eq_ignore_ascii_case(o))).collect();
    if experiments.is_empty() {
        anyhow::bail!(
            "--only {only:?} matches no experiment of the suite (its experiments: {})",
            def.experiments.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(", ")
        );
    }
    let specs = PolicySpec::agents(policies, Selection::Greedy, false);
    let agents: Vec<String> = specs.iter().map(|s| s.label()).collect();
    let (mut rows, mut level_texts, mut levels, mut loaded) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for e in &experiments {
        let path = levels_dir.join(&e.level);
        let text = crate::util::read_text_bounded(&path, crate::limits::MAX_LEVEL_BYTES)
            .map_err(|error| crate::level::LevelError::Io { path: path.clone(), error })
            .with_context(|| format!("experiment {}", e.name))?;
        let level = crate::level::Level::parse(&text, &path).and_then(|l| l.with_sets(&path, &e.set)).with_context(|| format!("experiment {}", e.name))?;
        let (mut cells, mut row_policies) = (Vec::with_capacity(specs.len()), Vec::with_capacity(specs.len()));
        for spec in &specs {
            let text = match spec {
                PolicySpec::Onnx { path, .. } => path.display().to_string(),
                other => other.label(),
            };
            // The contract is checked against this level's config; the model's own level
            // name is not required to match (a policy runs wherever its contract fits).
            match spec.resolve(&level.config, None) {
                Ok((l, _warnings)) => {
                    let (identity, sha256) = l.identity();
                    cells.push(PlannedCell::Play { policy: text, identity, sha256 });
                    row_policies.push(Some(l));
                }
                Err(err) if err.is_contract_mismatch() => {
                    cells.push(PlannedCell::DoesNotFit { reason: err.to_string() });
                    row_policies.push(None);
                }
                // A model that cannot be read or run, or no backend: the run fails, naming it.
                Err(err) => return Err(anyhow::Error::new(err).context(format!("{} on {}", spec.label(), e.name))),
            }
        }
        rows.push(PlannedRow {
            name: e.name.clone(),
            what: e.what.clone(),
            level: e.level.clone(),
            level_file: path.display().to_string(),
            set: e.set.clone(),
            published: e.published.clone(),
            cells,
        });
        level_texts.push(text);
        levels.push(level);
        loaded.push(row_policies);
    }
    let plan = SuitePlan {
        protocol: !quick && only.is_empty(),
        seed: def.test_seed,
        episodes: if quick { def.quick_episodes } else { def.episodes },
        agents,
        published_source: def.published_source.clone(),
        rows,
    };
    Ok(Planned { plan, specs, level_texts, levels, policies: loaded })
}

impl SuitePlan {
    /// The report of the plan's cells played: `results[row][agent]` holds a played cell's
    /// episodes (any order; every index `0..episodes` once) and None for a cell that does
    /// not fit. Results that do not match the plan are an error saying where.
    pub fn report(&self, results: Vec<Vec<Option<Vec<EpisodeResult>>>>) -> anyhow::Result<SuiteReport> {
        if results.len() != self.rows.len() {
            anyhow::bail!("results for {} experiments, the plan has {}", results.len(), self.rows.len());
        }
        let mut rows = Vec::with_capacity(self.rows.len());
        for (r, got) in self.rows.iter().zip(results) {
            if got.len() != r.cells.len() {
                anyhow::bail!("{}: results for {} agents, the plan has {}", r.name, got.len(), r.cells.len());
            }
            let mut cells = Vec::with_capacity(got.len());
            for ((planned, eps), agent) in r.cells.iter().zip(got).zip(&self.agents) {
                cells.push(match (planned, eps) {
                    (PlannedCell::Play { identity, sha256, .. }, Some(eps)) => {
                        let report = AgentReport::new(agent.clone(), identity.clone(), sha256.clone(), eps);
                        if report.episodes.len() != self.episodes || report.episodes.iter().enumerate().any(|(i, e)| e.index != i) {
                            anyhow::bail!(
                                "{agent} on {}: the results are not episodes 0..{} once each ({} results)",
                                r.name,
                                self.episodes,
                                report.episodes.len()
                            );
                        }
                        let wins = report.episodes.iter().filter(|e| e.outcome == Outcome::Success).count();
                        let interval = wilson(wins, report.episodes.len());
                        Cell::Played { report, interval }
                    }
                    (PlannedCell::DoesNotFit { reason }, None) => Cell::DoesNotFit { reason: reason.clone() },
                    (PlannedCell::Play { .. }, None) => anyhow::bail!("{agent} on {}: no results for a cell that fits", r.name),
                    (PlannedCell::DoesNotFit { .. }, Some(_)) => anyhow::bail!("{agent} on {}: results for a cell that does not fit", r.name),
                });
            }
            let level = if r.set.is_empty() { r.level.clone() } else { format!("{} --set {}", r.level, r.set.join(" --set ")) };
            rows.push(Row { name: r.name.clone(), what: r.what.clone(), level, set: r.set.clone(), published: r.published.clone(), cells });
        }
        Ok(SuiteReport {
            protocol: self.protocol,
            seed: self.seed,
            episodes: self.episodes,
            agents: self.agents.clone(),
            published_source: self.published_source.clone(),
            rows,
        })
    }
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
                r.published
                    .iter()
                    .map(|p| if p.agent == "best" { format!("{:.2}", p.success) } else { format!("{} {:.2}", p.agent, p.success) })
                    .collect::<Vec<_>>()
                    .join(", ")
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

    /// What `bge suite` prints: the header, the table and the notes.
    pub fn text(&self) -> String {
        let notes = self.notes();
        let mut s = self.header() + &self.table();
        if !notes.is_empty() {
            s += &format!("\n{notes}");
        }
        s
    }

    /// The kinds of ending the tables and charts show: all but `other failure`, which is
    /// shown only where some episode ended that way.
    pub fn endings(&self) -> Vec<Ending> {
        let played: Vec<&AgentReport> =
            self.rows.iter().flat_map(|r| &r.cells).filter_map(|c| if let Cell::Played { report, .. } = c { Some(report) } else { None }).collect();
        Ending::ALL.into_iter().filter(|k| *k != Ending::OtherFailure || played.iter().any(|r| k.share(&r.episodes) > 0.0)).collect()
    }

    /// The outcome mix per cell (success, which body left, truncation) and mean length.
    pub fn outcomes(&self) -> String {
        let kinds = self.endings();
        let mut s = String::from("| experiment | agent |");
        for k in &kinds {
            s += &format!(" {} |", k.name());
        }
        s += " mean length |\n|---|---|";
        s += &"---|".repeat(kinds.len() + 1);
        s += "\n";
        for r in &self.rows {
            for (a, c) in self.agents.iter().zip(&r.cells) {
                if let Cell::Played { report, .. } = c {
                    s += &format!("| {} | {} |", r.name, crate::util::printable(a));
                    for k in &kinds {
                        s += &format!(" {:.3} |", k.share(&report.episodes));
                    }
                    s += &format!(" {:.1} |\n", report.metrics.mean_length);
                }
            }
        }
        s
    }

    /// The `--json` report.
    pub fn to_json(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(self)
    }

    /// Writes the `--report` folder: report.md (the tables and the charts), report.json
    /// and the charts (success.svg, lengths.svg, outcomes.svg).
    pub fn write_dir(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut md = format!("# bge suite\n\n{}", self.text());
        md += &format!("\nPublished: {}.\n\n", self.published_source);
        md +=
            "![Success rate per experiment and agent, with its 95% interval](success.svg)\n\n## Experiments\n\n| experiment | level | what |\n|---|---|---|\n";
        for r in &self.rows {
            md += &format!("| {} | `{}` | {} |\n", r.name, r.level, r.what);
        }
        md += &format!("\n## Outcomes\n\n{}\n![How the episodes ended, per experiment and agent](outcomes.svg)\n\n", self.outcomes());
        md += "## Episode lengths\n\n![Episode-length distributions per experiment and agent](lengths.svg)\n";
        let mut files = vec![("report.md", md), ("report.json", self.to_json()?)];
        files.extend(super::suite_charts::charts(self)?);
        for (name, text) in files {
            let p = dir.join(name);
            crate::util::write_atomic(&p, text.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
        }
        Ok(())
    }
}

pub fn run(a: SuiteArgs) -> anyhow::Result<ExitCode> {
    let def = suite()?;
    let outputs: Vec<(&str, &std::path::Path)> =
        [("--json", &a.json), ("--report", &a.report)].into_iter().filter_map(|(w, p)| Some((w, p.as_deref()?))).collect();
    let inputs: Vec<(&str, &std::path::Path)> =
        a.policy.iter().filter(|p| !matches!(p.as_str(), "random" | "expert")).map(|p| ("the policy", std::path::Path::new(p))).collect();
    crate::util::check_distinct_outputs(&inputs, &outputs).map_err(anyhow::Error::msg)?;
    if let Some(p) = &a.json {
        crate::util::check_output(p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    // Every level read and every policy checked before any episode runs.
    let planned = plan(&def, &a.policy, a.quick, &a.only, &a.levels)?;
    let plan = &planned.plan;
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    let bar = ProgressBar::new((plan.episodes * plan.agents.len() * plan.rows.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} {msg} [{bar:30}] {pos}/{len} episodes ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut results = Vec::with_capacity(plan.rows.len());
    for ((row, level), policies) in plan.rows.iter().zip(&planned.levels).zip(&planned.policies) {
        let mut got = Vec::with_capacity(policies.len());
        for ((agent, spec), loaded) in plan.agents.iter().zip(&planned.specs).zip(policies) {
            let Some(loaded) = loaded else {
                bar.inc(plan.episodes as u64);
                got.push(None);
                continue;
            };
            bar.set_message(format!("{agent} on {}", row.name));
            let opts =
                EvalOptions { episodes: plan.episodes, seed: plan.seed, jobs, batch: spec.default_batch(), curriculum_final: true, record_offset: 0, first: 0 };
            got.push(Some(crate::eval::evaluate(level, loaded, &opts, &|_r| bar.inc(1)).with_context(|| format!("{agent} on {}", row.name))?));
        }
        results.push(got);
    }
    bar.finish_and_clear();
    let report = plan.report(results)?;
    print!("{}", report.text());
    if let Some(p) = &a.json {
        crate::util::write_atomic(p, report.to_json()?.as_bytes()).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(dir) = &a.report {
        report.write_dir(dir)?;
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

    fn episode(index: usize, outcome: Outcome, left_world: Option<BodyId>) -> EpisodeResult {
        EpisodeResult { index, seed: index as u64, reward: 0.0, length: 10, outcome, left_world }
    }

    #[test]
    fn a_plan_takes_only_results_that_match_it() {
        let plan = SuitePlan {
            protocol: false,
            seed: 1,
            episodes: 3,
            agents: vec!["m".into(), "expert".into()],
            published_source: String::new(),
            rows: vec![PlannedRow {
                name: "Exp II".into(),
                what: String::new(),
                level: "exp2.ron".into(),
                level_file: "levels/exp2.ron".into(),
                set: vec![],
                published: vec![],
                cells: vec![
                    PlannedCell::DoesNotFit { reason: "channels".into() },
                    PlannedCell::Play { policy: "expert".into(), identity: "expert".into(), sha256: None },
                ],
            }],
        };
        let eps = |n: usize| {
            (0..n)
                .rev()
                .map(|i| episode(i, if i == 0 { Outcome::Success } else { Outcome::Failure }, (i > 0).then_some(BodyId::Clutter(0))))
                .collect::<Vec<_>>()
        };
        let r = plan.report(vec![vec![None, Some(eps(3))]]).unwrap();
        match &r.rows[0].cells[1] {
            Cell::Played { report, interval } => {
                assert_eq!(report.episodes.iter().map(|e| e.index).collect::<Vec<_>>(), [0, 1, 2], "sorted by index");
                assert_eq!(*interval, wilson(1, 3));
                assert!((Ending::ClutterOut.share(&report.episodes) - 2.0 / 3.0).abs() < 1e-12);
            }
            other => panic!("{other:?}"),
        }
        assert!(r.text().contains("- m on Exp II: does not fit: channels"), "{}", r.text());
        let err = |res: Vec<Vec<Option<Vec<EpisodeResult>>>>| format!("{:#}", plan.report(res).unwrap_err());
        assert!(err(vec![vec![None, Some(eps(2))]]).contains("not episodes 0..3"));
        assert!(err(vec![vec![None, None]]).contains("no results for a cell that fits"));
        assert!(err(vec![vec![Some(eps(3)), Some(eps(3))]]).contains("results for a cell that does not fit"));
        assert!(err(vec![]).contains("results for 0 experiments"));
    }

    #[test]
    fn an_ending_names_the_body_that_left() {
        assert_eq!(Ending::of(&episode(0, Outcome::Failure, Some(BodyId::Goal))), Ending::GoalOut);
        assert_eq!(Ending::of(&episode(0, Outcome::Failure, Some(BodyId::Gripper))), Ending::GripperOut);
        assert_eq!(Ending::of(&episode(0, Outcome::Failure, Some(BodyId::Clutter(3)))), Ending::ClutterOut);
        assert_eq!(Ending::of(&episode(0, Outcome::Failure, None)), Ending::OtherFailure);
        assert_eq!(Ending::of(&episode(0, Outcome::Truncated, None)), Ending::Truncation);
        assert_eq!(Ending::of(&episode(0, Outcome::Success, None)), Ending::Success);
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
