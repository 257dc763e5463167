//! What an evaluation reports: the header and table `bge eval` prints, its `--json` report
//! and its `--csv` rows, built from each agent's episode results. They live here, once, so
//! that a distributed evaluation (`python -m bge.ray eval`) that merges the results of many
//! tasks prints and writes exactly what `bge eval` does for the same episodes.

use super::{EpisodeResult, Metrics};
use crate::config::EnvConfig;
use serde::Serialize;

/// The curriculum stage a report names: `none` for a level without a curriculum, else
/// `final` or `first`.
pub fn curriculum_stage(level: &crate::level::Level, curriculum_final: bool) -> &'static str {
    if level.curriculum.is_none() {
        "none"
    } else if curriculum_final {
        "final"
    } else {
        "first"
    }
}

/// One agent's column: what it is and its episodes (in index order).
#[derive(Debug, Clone, Serialize)]
pub struct AgentReport {
    /// The column's name ([`crate::policy::PolicySpec::label`]).
    pub name: String,
    /// `random`, `expert` or the model's path.
    pub policy: String,
    /// The model file's sha256.
    pub sha256: Option<String>,
    /// The metrics of SPEC §9 over its episodes.
    pub metrics: Metrics,
    /// Its episodes, by index.
    pub episodes: Vec<EpisodeResult>,
}

impl AgentReport {
    /// The column of an agent's episodes (sorted by index here, whatever order they came in).
    pub fn new(name: String, policy: String, sha256: Option<String>, mut episodes: Vec<EpisodeResult>) -> AgentReport {
        episodes.sort_by_key(|r| r.index);
        AgentReport { name, policy, sha256, metrics: Metrics::of(&episodes), episodes }
    }
}

/// A whole evaluation's report (`bge eval --json`).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The level's name.
    pub level: String,
    /// The level file as given.
    pub level_file: String,
    /// The run's seed (in JSON its decimal string: [`crate::record::u64_text`]).
    #[serde(with = "crate::record::u64_text")]
    pub seed: u64,
    /// Episodes per agent.
    pub episodes: usize,
    /// The parameters in force (their `seed` a decimal string).
    #[serde(with = "crate::record::u64_text::config")]
    pub config: EnvConfig,
    /// `none`, `first` or `final`.
    pub curriculum_stage: String,
    /// One column per agent.
    pub agents: Vec<AgentReport>,
}

impl Report {
    /// The line `bge eval` prints above its table (with the blank line after it).
    pub fn header(&self) -> String {
        format!(
            "{} ({}): {} episodes per agent, seed {}, curriculum stage: {}\n\n",
            crate::util::printable(&self.level),
            crate::util::printable(&self.level_file),
            self.episodes,
            self.seed,
            self.curriculum_stage
        )
    }

    /// The table of every agent's metrics.
    pub fn table(&self) -> String {
        let names: Vec<String> = self.agents.iter().map(|a| a.name.clone()).collect();
        let metrics: Vec<Metrics> = self.agents.iter().map(|a| a.metrics.clone()).collect();
        table(&names, &metrics)
    }

    /// The `--json` report.
    pub fn to_json(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(self)
    }

    /// The `--csv` rows: one per agent.
    pub fn to_csv(&self) -> Result<Vec<u8>, csv::Error> {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.write_record([
            "agent",
            "episodes",
            "mean_reward",
            "std_reward",
            "mean_length",
            "std_length",
            "efficiency",
            "success_rate",
            "failure_rate",
            "truncation_rate",
        ])?;
        for r in &self.agents {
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
        w.into_inner().map_err(|e| csv::Error::from(e.into_error()))
    }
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
