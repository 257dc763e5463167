//! The `bge` command line: a thin shell over the library.

use std::process::ExitCode;

fn main() -> ExitCode {
    bge_cli::main()
}

mod bge_cli {
    pub use bge::cli::main;
}
