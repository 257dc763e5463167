//! BGE's integration tests: one binary, a module per concern.

mod cli;
mod determinism;
mod expert;
mod golden;
mod harden;
mod levels;
mod onnx;
mod record;
mod scenarios;
#[cfg(feature = "window")]
mod window;

use std::path::PathBuf;

/// A path under the repository root.
pub fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A fresh scratch folder under the target dir, for files a test writes.
pub fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// An environment for a level file under the repository root, with overrides.
pub fn env_for(level: &str, sets: &[&str]) -> bge::env::Env {
    let ov: Vec<_> = sets.iter().map(|s| bge::config::parse_override(s).unwrap()).collect();
    bge::env::Env::from_path(repo(level), &ov).unwrap_or_else(|e| panic!("{level}: {e}"))
}
