//! `bge model info FILE` and `bge model verify FILE --reference REF.json`.

use crate::policy::{OnnxPolicy, Selection};
use anyhow::{Context, bail};
use clap::Subcommand;
use std::path::PathBuf;
use std::process::ExitCode;

/// Model subcommands.
#[derive(Debug, Subcommand)]
pub enum ModelCommand {
    /// Show a model's input, outputs, metadata and the backend; with --level, check it fits.
    Info {
        /// The `.onnx` file.
        model: PathBuf,
        /// Check the model against this level.
        #[arg(long)]
        level: Option<PathBuf>,
    },
    /// Run a model on a reference input and compare every output with the reference values
    /// (a `NAME.ref.json` as `tools/make_fixtures.py` writes them).
    Verify {
        /// The `.onnx` file.
        model: PathBuf,
        /// The reference JSON; its `input` names the raw uint8 input file beside it.
        #[arg(long)]
        reference: PathBuf,
        /// Largest allowed absolute difference.
        #[arg(long, default_value_t = 1e-5)]
        tolerance: f32,
    },
}

#[derive(serde::Deserialize)]
struct Reference {
    input: String,
    input_shape: Vec<usize>,
    outputs: std::collections::BTreeMap<String, RefOutput>,
}

#[derive(serde::Deserialize)]
struct RefOutput {
    shape: Vec<i64>,
    data: Vec<f64>,
}

pub fn run(cmd: ModelCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        ModelCommand::Info { model, level } => {
            let mut p = OnnxPolicy::load(&model, Selection::Greedy)?;
            // Names and values come from the file: escaped before they reach the terminal.
            let show = crate::util::printable;
            println!("{}", show(&model.display().to_string()));
            println!("  backend: {}", crate::policy::onnx::backend()?.name);
            println!("  sha256: {}", p.sha256);
            println!("  input: `{}` [batch, {}, 84, 84]", show(p.input_name()), p.channels());
            println!("  outputs: {} (acting on `{:?}`)", show(&p.output_names().join(", ")), p.output_kind());
            if p.meta.all.is_empty() {
                println!("  metadata: none");
            }
            for (k, v) in &p.meta.all {
                println!("  {} = {}", show(k), show(v));
            }
            if let Some(l) = level {
                let lvl = crate::level::Level::load(&l)?;
                for w in p.check(&lvl.config, Some(&lvl.name))? {
                    eprintln!("warning: {}", show(&w));
                }
                // The declared shapes are the file's word: one run on a blank observation
                // checks what the model really outputs.
                p.probe()?;
                println!("  fits {}", show(&l.display().to_string()));
            }
            Ok(ExitCode::SUCCESS)
        }
        ModelCommand::Verify { model, reference, tolerance } => {
            let text = crate::util::read_text_bounded(&reference, crate::limits::MAX_DATA_BYTES).with_context(|| format!("reading {}", reference.display()))?;
            let r: Reference = serde_json::from_str(&text).with_context(|| format!("{}: not a reference file", reference.display()))?;
            let input_path = reference.parent().unwrap_or(std::path::Path::new(".")).join(&r.input);
            let input = crate::util::read_bounded(&input_path, crate::limits::MAX_DATA_BYTES).with_context(|| format!("reading {}", input_path.display()))?;
            // The shape is the reference file's word: checked (no zero extent, no product
            // that overflows) before it divides anything.
            let volume = r.input_shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d)).filter(|_| r.input_shape.iter().all(|&d| d > 0));
            if r.input_shape.len() != 4 || volume != Some(input.len()) {
                bail!("{}: {} bytes do not make the shape {:?} (4 extents, each at least 1)", input_path.display(), input.len(), r.input_shape);
            }
            if (r.input_shape[0] as u64) > crate::limits::MAX_BATCH {
                bail!("{}: a batch of {} is more than the limit of {}", reference.display(), r.input_shape[0], crate::limits::MAX_BATCH);
            }
            let mut p = OnnxPolicy::load(&model, Selection::Greedy)?;
            let per = input.len() / r.input_shape[0];
            let obs: Vec<&[u8]> = input.chunks_exact(per).collect();
            let names: Vec<&str> = r.outputs.keys().map(|k| k.as_str()).collect();
            let got = p.run_named(&obs, &names)?;
            let mut worst = 0f32;
            for ((name, want), got) in r.outputs.iter().zip(got) {
                let (shape, data) = got.with_context(|| format!("the model has no output `{name}`"))?;
                if shape != want.shape {
                    bail!("output `{name}`: shape {shape:?}, the reference has {:?}", want.shape);
                }
                let diff = data.iter().zip(&want.data).map(|(a, b)| (*a as f64 - b).abs() as f32).fold(0f32, f32::max);
                println!("  {name}: max abs diff {diff:.3e}");
                worst = worst.max(diff);
            }
            let backend = crate::policy::onnx::backend()?.name.clone();
            if worst > tolerance {
                bail!("{}: outputs differ from the reference by {worst:.3e} > {tolerance:e} on {backend}", model.display());
            }
            println!("{}: matches {} within {tolerance:e} on {backend}", model.display(), reference.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}
