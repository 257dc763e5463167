//! ONNX policies: reference outputs from Python onnxruntime, for the in-process backend (ONNX
//! Runtime from `ORT_DYLIB_PATH`, which `tools/test.sh` sets; tract in a `--features tract`
//! build without it), for a real ONNX Runtime and for tract each in a child process (the
//! backend is chosen once per process); the metadata checks and the bad-model errors.

use crate::repo;
use bge::config::EnvConfig;
use bge::policy::{OnnxPolicy, PolicyError, Selection};
use std::process::Command;

const MODELS: [&str; 5] = ["ppo_gray", "a2c_gray", "dqn_gray", "ppo_rgb", "ppo_nometa"];

#[derive(serde::Deserialize)]
struct Reference {
    input_shape: Vec<usize>,
    outputs: std::collections::BTreeMap<String, RefOut>,
}
#[derive(serde::Deserialize)]
struct RefOut {
    shape: Vec<i64>,
    data: Vec<f64>,
}

fn fixture(name: &str) -> std::path::PathBuf {
    repo(&format!("tests/fixtures/{name}"))
}

#[test]
fn in_process_backend_matches_python_onnxruntime_within_1e_5() {
    for m in MODELS {
        let r: Reference = serde_json::from_str(&std::fs::read_to_string(fixture(&format!("{m}.ref.json"))).unwrap()).unwrap();
        let input = std::fs::read(fixture(&format!("{m}.input.bin"))).unwrap();
        let mut p = OnnxPolicy::load(&fixture(&format!("{m}.onnx")), Selection::Greedy).unwrap();
        let per = input.len() / r.input_shape[0];
        let obs: Vec<&[u8]> = input.chunks_exact(per).collect();
        let names: Vec<&str> = r.outputs.keys().map(|s| s.as_str()).collect();
        let got = p.run_named(&obs, &names).unwrap();
        for ((name, want), got) in r.outputs.iter().zip(got) {
            let (shape, data) = got.unwrap_or_else(|| panic!("{m}: no output {name}"));
            assert_eq!(shape, want.shape, "{m}.{name}");
            for (a, b) in data.iter().zip(&want.data) {
                assert!((*a as f64 - b).abs() <= 1e-5, "{m}.{name}: {a} vs {b}");
            }
        }
        // Batched and one-by-one inference agree, so batching never changes an action.
        let batched = p.infer(&obs).unwrap();
        let single: Vec<f32> = obs.iter().flat_map(|o| p.infer(&[o]).unwrap()).collect();
        for (a, b) in batched.iter().zip(&single) {
            assert!((a - b).abs() <= 1e-5, "{m}: batch {a} vs single {b}");
        }
    }
}

/// `bge model verify` of every reference model in a child process, with `ORT_DYLIB_PATH` set
/// to `ort` (or removed): each must match Python's onnxruntime outputs and say it ran on
/// `backend`.
fn verify_reference_models(ort: Option<&std::path::Path>, backend: &str) {
    for m in MODELS {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_bge"));
        cmd.args(["model", "verify", &format!("tests/fixtures/{m}.onnx"), "--reference", &format!("tests/fixtures/{m}.ref.json")]).current_dir(repo(""));
        match ort {
            Some(lib) => cmd.env("ORT_DYLIB_PATH", lib),
            None => cmd.env_remove("ORT_DYLIB_PATH"),
        };
        let o = cmd.output().unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{m}: {}{}", out, String::from_utf8_lossy(&o.stderr));
        assert!(out.contains(&format!("on {backend}")), "{m}: expected it to run on {backend}: {out}");
    }
}

#[test]
fn onnx_runtime_matches_python_onnxruntime_within_1e_5() {
    // The real ONNX Runtime: $BGE_ORT_DYLIB (tools/test.sh sets it), else the onnxruntime
    // wheel in a venv tools/venv.sh or tools/ort.sh makes. It is the default backend, so
    // without it the test fails, naming where it looked.
    let lib = std::env::var_os("BGE_ORT_DYLIB").filter(|v| !v.is_empty()).map(std::path::PathBuf::from).or_else(venv_onnxruntime).unwrap_or_else(|| {
        panic!("no ONNX Runtime library: set BGE_ORT_DYLIB to the onnxruntime wheel's capi/libonnxruntime.so.* (bash tools/test.sh does; bash tools/ort.sh prints one)")
    });
    verify_reference_models(Some(&lib), "onnxruntime");
    // And a whole evaluation runs on it.
    let o = Command::new(env!("CARGO_BIN_EXE_bge"))
        .args(["eval", "levels/exp3.ron", "--episodes", "3", "--policy", "tests/fixtures/ppo_gray.onnx", "--no-baseline"])
        .env("ORT_DYLIB_PATH", &lib)
        .current_dir(repo(""))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// In a build with tract, it runs the reference models in a process without
/// `ORT_DYLIB_PATH`.
#[cfg(feature = "tract")]
#[test]
fn tract_matches_python_onnxruntime_within_1e_5() {
    verify_reference_models(None, "tract");
}

/// Without tract built in, a model and no `ORT_DYLIB_PATH` is one clear error (exit 1, no
/// panic) that says how to get a backend; `random` and `expert` need none.
#[cfg(not(feature = "tract"))]
#[test]
fn without_a_backend_a_model_is_refused_saying_how_to_get_one() {
    let o = Command::new(env!("CARGO_BIN_EXE_bge"))
        .args(["eval", "levels/exp3.ron", "--episodes", "2", "--policy", "tests/fixtures/ppo_gray.onnx", "--no-baseline"])
        .env_remove("ORT_DYLIB_PATH")
        .current_dir(repo(""))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(bge::policy::onnx::backend::NO_BACKEND), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let o = Command::new(env!("CARGO_BIN_EXE_bge"))
        .args(["eval", "levels/exp3.ron", "--episodes", "2", "--policy", "expert"])
        .env_remove("ORT_DYLIB_PATH")
        .current_dir(repo(""))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn cfg(sets: &[&str]) -> EnvConfig {
    let mut c = EnvConfig::default();
    for s in sets {
        let (k, v) = bge::config::parse_override(s).unwrap();
        c.set(&k, &v).unwrap();
    }
    c
}

#[test]
fn metadata_is_checked_against_the_level() {
    let p = OnnxPolicy::load(&fixture("ppo_gray.onnx"), Selection::Greedy).unwrap();
    assert!(p.check(&cfg(&[]), Some("exp3")).unwrap().is_empty());
    let e = p.check(&cfg(&[]), Some("exp2")).unwrap_err().to_string();
    assert!(e.contains("exp3") && e.contains("exp2"), "{e}");
    let e = p.check(&cfg(&["transpose=false"]), Some("exp3")).unwrap_err().to_string();
    assert!(e.contains("transpose") && e.contains("the model says true") && e.contains("the level says false"), "{e}");
    let e = p.check(&cfg(&["agent_act_repeat=2"]), Some("exp3")).unwrap_err().to_string();
    assert!(e.contains("agent_act_repeat"), "{e}");
    let e = p.check(&cfg(&["grayscale=false"]), Some("exp3")).unwrap_err().to_string();
    assert!(e.contains("the model says 4 input channels") && e.contains("the level says 12 (4 frames × 3 channels)"), "{e}");
    let rgb = OnnxPolicy::load(&fixture("ppo_rgb.onnx"), Selection::Greedy).unwrap();
    assert!(rgb.check(&cfg(&["grayscale=false"]), None).unwrap().is_empty());
    let e = rgb.check(&cfg(&["grayscale=false", "agent_history_len=4", "transpose=false"]), None).unwrap_err().to_string();
    assert!(e.contains("transpose"), "{e}");
    // No metadata: accepted with a warning when the shape fits.
    let bare = OnnxPolicy::load(&fixture("ppo_nometa.onnx"), Selection::Greedy).unwrap();
    let w = bare.check(&cfg(&["transpose=false"]), Some("exp3")).unwrap();
    assert_eq!(w.len(), 1);
    assert!(w[0].contains("no bge.obs metadata"), "{w:?}");
    assert!(bare.check(&cfg(&["agent_history_len=3"]), Some("exp3")).is_err());
}

#[test]
fn bad_models_are_clear_errors() {
    let e = OnnxPolicy::load(&fixture("wrong_shape.onnx"), Selection::Greedy).err().unwrap();
    assert!(matches!(e, PolicyError::InputShape { .. }), "{e}");
    assert!(e.to_string().contains("64, 64"), "{e}");
    let e = OnnxPolicy::load(&fixture("no_outputs.onnx"), Selection::Greedy).err().unwrap();
    assert!(matches!(e, PolicyError::MissingOutput { .. }), "{e}");
    assert!(e.to_string().contains("`features`"), "{e}");
    let dir = crate::scratch("bad-models");
    let text = dir.join("text.onnx");
    std::fs::write(&text, "this is not a model\n").unwrap();
    let e = OnnxPolicy::load(&text, Selection::Greedy).err().unwrap();
    assert!(matches!(e, PolicyError::NotOnnx { .. }), "{e}");
    assert!(e.to_string().contains("text.onnx"), "{e}");
    let bytes = std::fs::read(fixture("ppo_gray.onnx")).unwrap();
    for cut in [10, bytes.len() / 2, bytes.len() - 7] {
        let t = dir.join("truncated.onnx");
        std::fs::write(&t, &bytes[..cut]).unwrap();
        let e = OnnxPolicy::load(&t, Selection::Greedy).err().unwrap_or_else(|| panic!("cut at {cut} was accepted"));
        assert!(e.to_string().contains("truncated.onnx"), "{e}");
    }
    let e = OnnxPolicy::load(&dir.join("missing.onnx"), Selection::Greedy).err().unwrap();
    assert!(matches!(e, PolicyError::Io { .. }), "{e}");
}

#[test]
fn selection_is_seeded_and_greedy_is_argmax() {
    let r: Reference = serde_json::from_str(&std::fs::read_to_string(fixture("ppo_gray.ref.json")).unwrap()).unwrap();
    let input = std::fs::read(fixture("ppo_gray.input.bin")).unwrap();
    let per = input.len() / 3;
    let obs: Vec<&[u8]> = input.chunks_exact(per).collect();
    let logits = &r.outputs["logits"].data;
    let want: Vec<u8> = (0..3)
        .map(|i| {
            let row: Vec<f32> = logits[i * 4..i * 4 + 4].iter().map(|&x| x as f32).collect();
            bge::policy::onnx::argmax(&row) as u8
        })
        .collect();
    let mut p = OnnxPolicy::load(&fixture("ppo_gray.onnx"), Selection::Greedy).unwrap();
    let mut rngs: Vec<_> = (0..3).map(bge::eval::action_rng).collect();
    let mut acts = Vec::new();
    p.act_on(&obs, &mut rngs, &mut acts).unwrap();
    assert_eq!(acts, want);
    let sample = |seed: u64| {
        let mut p = OnnxPolicy::load(&fixture("ppo_gray.onnx"), Selection::Sample).unwrap();
        let mut rngs: Vec<_> = (0..3).map(|i| bge::eval::action_rng(seed + i)).collect();
        let mut out = Vec::new();
        for _ in 0..20 {
            let mut a = Vec::new();
            p.act_on(&obs, &mut rngs, &mut a).unwrap();
            out.extend(a);
        }
        out
    };
    assert_eq!(sample(5), sample(5));
    assert!(sample(5).iter().any(|&a| a != sample(5)[0]), "sampling varies");
}

#[test]
fn every_shipped_model_has_a_card_and_fits_its_level() {
    let mut n = 0;
    for e in std::fs::read_dir(repo("models")).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_none_or(|x| x != "onnx") {
            continue;
        }
        n += 1;
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let card = std::fs::read_to_string(path.with_extension("md")).unwrap_or_else(|_| panic!("{stem}: no model card"));
        let level = stem.split('_').next().unwrap();
        assert!(card.contains(&format!("levels/{level}.ron")), "{stem}: the card names its level");
        assert!(card.contains("| metric |") && card.contains("random"), "{stem}: the card has the evaluation table against random");
        let o = Command::new(env!("CARGO_BIN_EXE_bge"))
            .args(["model", "info", path.to_str().unwrap(), "--level", &format!("levels/{level}.ron")])
            .current_dir(repo(""))
            .output()
            .unwrap();
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success() && out.contains("fits"), "{stem}: {out}{}", String::from_utf8_lossy(&o.stderr));
    }
    assert!(n >= 3, "models/ ships the trained policies ({n} found)");
}

#[test]
fn hostile_models_are_refused_before_the_backend_sees_them() {
    // tests/fixtures/hostile (tools/make_fixtures.py --fuzz-seeds): graph-valid models of
    // the kinds that panicked or aborted inside tract, each refused with its reason.
    for (name, want) in [
        ("tile", "operator Tile"),
        ("gather", "operator Gather"),
        ("huge_pads", "`pads`"),
        ("broadcast", "would hold more than"),
        ("wide_conv", "would hold more than"),
        ("string_output", "element type 8"),
        ("subgraph", "operator If"),
    ] {
        let path = crate::repo(&format!("tests/fixtures/hostile/{name}.onnx"));
        let e = match bge::policy::OnnxPolicy::load(&path, bge::policy::Selection::Greedy) {
            Ok(_) => panic!("{name}: loaded"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(&format!("{name}.onnx")) && e.contains("refused before loading") && e.contains(want), "{name}: {e}");
    }
}

/// The onnxruntime wheel's library in the venv of tools/venv.sh ($BGE_CACHE/venv-py, by
/// default ~/.cache/bge/venv-py), if there is one.
fn venv_onnxruntime() -> Option<std::path::PathBuf> {
    let cache = std::env::var_os("BGE_CACHE")
        .map(std::path::PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| std::path::Path::new(&h).join(".cache/bge")))?;
    ["venv-py", "venv-ort"].iter().find_map(|v| onnxruntime_in(&cache.join(v).join("lib")))
}

fn onnxruntime_in(lib: &std::path::Path) -> Option<std::path::PathBuf> {
    for py in std::fs::read_dir(lib).ok()?.flatten() {
        let capi = py.path().join("site-packages/onnxruntime/capi");
        let Ok(entries) = std::fs::read_dir(&capi) else { continue };
        let mut found: Vec<_> =
            entries.flatten().map(|e| e.path()).filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so."))).collect();
        found.sort();
        if let Some(p) = found.pop() {
            return Some(p);
        }
    }
    None
}
