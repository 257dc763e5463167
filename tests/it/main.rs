//! BGE's integration tests: one binary, a module per concern.

mod cli;
mod determinism;
mod exact;
mod expert;
mod golden;
mod harden;
mod levels;
mod onnx;
mod raster;
mod record;
mod scenarios;
mod suite;
#[cfg(feature = "window")]
mod window;

use std::path::PathBuf;

/// A PNG file as (width, height, RGB pixels row-major), whatever its colour type.
pub fn load_png(path: &std::path::Path) -> Result<(usize, usize, Vec<u8>), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = dec.read_info().map_err(|e| format!("{}: {e}", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().ok_or("image too large")?];
    let info = reader.next_frame(&mut buf).map_err(|e| format!("{}: {e}", path.display()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let rgb = buf[..w * h * channels]
        .chunks_exact(channels)
        .flat_map(|p| match channels {
            1 | 2 => [p[0]; 3],
            _ => [p[0], p[1], p[2]],
        })
        .collect();
    Ok((w, h, rgb))
}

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
