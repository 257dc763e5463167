//! `bge level check FILE…`, `bge level params`

use clap::Subcommand;
use std::path::PathBuf;
use std::process::ExitCode;

/// Level subcommands.
#[derive(Debug, Subcommand)]
pub enum LevelCommand {
    /// Validate level files: exit 0 when all are valid, 1 otherwise.
    Check {
        /// Level files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Print the parameter table (SPEC §7: key, type, default, range, meaning) as Markdown.
    Params,
}

pub fn run(cmd: LevelCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        LevelCommand::Params => {
            print!("{}", crate::config::params_markdown());
            Ok(ExitCode::SUCCESS)
        }
        LevelCommand::Check { files } => {
            let mut bad = 0;
            for f in &files {
                match crate::level::Level::load(f) {
                    Ok(l) => {
                        println!("{}: ok ({})", f.display(), crate::util::printable(&l.name));
                        for (a, b) in l.layout_overlaps() {
                            println!("{}: warning: the layout's {a} and {b} overlap", f.display());
                        }
                    }
                    Err(e) => {
                        eprintln!("{}", crate::util::printable(&e.to_string()));
                        bad += 1;
                    }
                }
            }
            Ok(if bad == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
        }
    }
}
