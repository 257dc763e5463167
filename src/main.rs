//! The `bge` command line: a thin shell over the library.

use std::process::ExitCode;

/// Counts allocations for `bge bench --allocs` (off, and nearly free, otherwise).
#[global_allocator]
static ALLOCATOR: bge::alloc_count::Counting = bge::alloc_count::Counting;

fn main() -> ExitCode {
    bge_cli::main()
}

mod bge_cli {
    pub use bge::cli::main;
}
