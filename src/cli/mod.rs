//! The command line: one module per subcommand. Errors are printed once, here, with their
//! chain of causes; the exit code is decided here too (0 ok, 1 failure, 2 usage).

mod bench;
mod eval;
mod fuzz;
mod level;
mod model;
mod obs;
mod record;
mod soak;
pub mod suite;
mod suite_charts;
pub mod window;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// BGE: a 2-D gripper pushing a goal object onto a target among clutter, for RL research.
#[derive(Debug, Parser)]
#[command(name = "bge", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Evaluate policies over seeded episodes and print the SPEC §9 table.
    Eval(eval::EvalArgs),
    /// The benchmark protocol: policies on the published experiments and BGE's harder
    /// cases, on the protocol's test seed, with intervals and the published results.
    Suite(suite::SuiteArgs),
    /// Write what the agent sees after a reset (and N steps) as PNGs.
    Obs(obs::ObsArgs),
    /// Level files: validate them.
    Level {
        /// What to do with levels.
        #[command(subcommand)]
        command: level::LevelCommand,
    },
    /// Measure environment and policy throughput.
    Bench(bench::BenchArgs),
    /// Re-simulate every episode of a recording and report "identical" or the first difference.
    Verify(record::VerifyArgs),
    /// Render a recorded episode as an animated GIF or a PNG sequence (headless, no GPU).
    Render(record::RenderArgs),
    /// Scrub through a recording: timeline, episodes, observations, reward plots (window).
    Replay(window::ReplayArgs),
    /// Watch a policy act live, or drive with the keyboard (window).
    Play(window::PlayArgs),
    /// The level editor (window).
    Edit(window::EditArgs),
    /// Fuzz an input parser with mutations of a seed corpus (a development tool).
    #[command(hide = true)]
    Fuzz(fuzz::FuzzArgs),
    /// Random play across levels and modes, checking every step's invariants (a development tool).
    #[command(hide = true)]
    Soak(soak::SoakArgs),
    /// ONNX models: inspect them, check them against reference outputs.
    Model {
        /// What to do with a model.
        #[command(subcommand)]
        command: model::ModelCommand,
    },
}

/// Parses the process arguments and runs the command.
pub fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprint!("{}", error_text(&e));
            ExitCode::from(1)
        }
    }
}

/// An error as the CLI prints it: the error, then each cause in its chain on a line of its
/// own, each printed once: a cause whose words the lines above already say (a library error
/// keeps its cause's text in its message and the cause itself as its `source`) is left out.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut said = e.to_string();
    // Messages quote what files hold (a level's name, a model's metadata): control
    // characters are escaped so that none reaches the terminal raw.
    let mut out = format!("error: {}\n", crate::util::printable(&said));
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !said.contains(&text) {
            out += &format!("  caused by: {}\n", crate::util::printable(&text));
            said += &text;
        }
    }
    out
}

/// Runs a parsed command.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Eval(a) => eval::run(a),
        Command::Suite(a) => suite::run(a),
        Command::Obs(a) => obs::run(a),
        Command::Level { command } => level::run(command),
        Command::Bench(a) => bench::run(a),
        Command::Model { command } => model::run(command),
        Command::Verify(a) => record::run_verify(a),
        Command::Render(a) => record::run_render(a),
        Command::Fuzz(a) => fuzz::run(a),
        Command::Soak(a) => soak::run(a),
        Command::Replay(a) if a.live.is_some() => record::run_replay_live(a),
        #[cfg(feature = "window")]
        Command::Replay(a) => crate::window::replay::run(a),
        #[cfg(feature = "window")]
        Command::Play(a) => crate::window::play::run(a),
        #[cfg(feature = "window")]
        Command::Edit(a) => crate::window::edit::run(a),
        #[cfg(not(feature = "window"))]
        Command::Replay(_) => window::headless("replay"),
        #[cfg(not(feature = "window"))]
        Command::Play(_) => window::headless("play"),
        #[cfg(not(feature = "window"))]
        Command::Edit(_) => window::headless("edit"),
    }
}

/// Loads a level and applies `--set` overrides ([`crate::level::Level::with_sets`]), naming
/// the file in any error.
pub(crate) fn load_level(path: &std::path::Path, sets: &[String]) -> anyhow::Result<crate::level::Level> {
    Ok(crate::level::Level::load(path)?.with_sets(path, sets)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn parses_eval_with_several_policies() {
        let c = Cli::try_parse_from(["bge", "eval", "levels/exp3.ron", "--policy", "a.onnx", "--policy", "random", "--episodes", "5"]).unwrap();
        match c.command {
            Command::Eval(a) => {
                assert_eq!(a.policy, vec!["a.onnx".to_string(), "random".to_string()]);
                assert_eq!(a.episodes, 5);
            }
            _ => panic!("not eval"),
        }
        assert!(Cli::try_parse_from(["bge", "eval"]).is_err());
        assert!(Cli::try_parse_from(["bge", "eval", "x.ron", "--episodes", "many"]).is_err());
    }

    #[test]
    fn an_error_prints_each_cause_once() {
        // A library error that says its cause and keeps it as its source: one line.
        let io = std::io::Error::new(std::io::ErrorKind::InvalidData, "bad magic");
        let e = anyhow::Error::new(crate::record::RecordError::format_from(std::path::Path::new("a.mcap"), "not an MCAP file", io));
        assert_eq!(error_text(&e), "error: a.mcap: not an MCAP file: bad magic\n");
        assert!(std::error::Error::source(e.downcast_ref::<crate::record::RecordError>().unwrap()).is_some(), "the cause is kept");
        // A context above it adds a line; a cause not yet said gets its own.
        let e = e.context("replaying");
        assert_eq!(error_text(&e), "error: replaying\n  caused by: a.mcap: not an MCAP file: bad magic\n");
        let e = anyhow::Error::new(std::io::Error::other("disk on fire")).context("writing x");
        assert_eq!(error_text(&e), "error: writing x\n  caused by: disk on fire\n");
    }
}
