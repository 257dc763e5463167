//! `bge suite`: the benchmark protocol.

use crate::repo;
use std::process::Command;

fn bge(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bge")).args(args).current_dir(repo("")).output().unwrap()
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn protocol() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(repo("levels/suite.json")).unwrap()).unwrap()
}

#[test]
fn a_suite_cell_is_bge_eval_on_the_same_level_and_seed() {
    let dir = crate::scratch("suite-eval");
    let (suite, eval) = (dir.join("suite.json"), dir.join("eval.json"));
    let o = bge(&["suite", "--policy", "models/exp3_distilled.onnx", "--quick", "--only", "exp ii", "--json", suite.to_str().unwrap(), "--jobs", "2"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("NOT the protocol"), "{out}");
    assert!(out.contains("| Exp II | PPO 1.00 |"), "{out}");
    let p = protocol();
    let (seed, episodes) = (p["test_seed"].as_u64().unwrap().to_string(), p["quick_episodes"].as_u64().unwrap().to_string());
    let o = bge(&[
        "eval", "levels/exp2.ron", "--policy", "models/exp3_distilled.onnx", "--any-level", "--episodes", &episodes, "--seed", &seed, "--json",
        eval.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (s, e) = (json(&suite), json(&eval));
    let cells = s["rows"][0]["cells"].as_array().unwrap();
    let agents = e["agents"].as_array().unwrap();
    assert_eq!(cells.len(), 3, "the policy, the expert and random");
    for (c, a) in cells.iter().zip(agents) {
        assert_eq!(c["status"], "played");
        assert_eq!(c["report"]["episodes"], a["episodes"], "{}: the suite's episodes are bge eval's", a["name"]);
        assert_eq!(c["report"]["metrics"], a["metrics"]);
        let (lo, hi) = (c["interval"][0].as_f64().unwrap(), c["interval"][1].as_f64().unwrap());
        let rate = a["metrics"]["success_rate"].as_f64().unwrap();
        assert!(lo <= rate && rate <= hi, "{lo} {rate} {hi}");
    }
}

#[test]
fn a_policy_whose_contract_does_not_fit_is_reported_not_run() {
    let dir = crate::scratch("suite-fit");
    let report = dir.join("report");
    let o = bge(&["suite", "--policy", "tests/fixtures/ppo_rgb.onnx", "--quick", "--only", "Exp II", "--report", report.to_str().unwrap()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("does not fit |"), "{out}");
    assert!(out.contains("on Exp II: does not fit:"), "{out}");
    let r = json(&report.join("report.json"));
    let cell = &r["rows"][0]["cells"][0];
    assert_eq!(cell["status"], "does_not_fit");
    assert!(cell.get("report").is_none());
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("## Outcomes") && md.contains("| Exp II | expert |"), "{md}");
    // An unknown experiment name is an error naming the suite's experiments.
    let o = bge(&["suite", "--policy", "random", "--only", "Exp XII"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("matches no experiment"));
}

#[test]
fn the_test_seed_is_no_seed_the_tools_use() {
    // Every integer on a line of the training, tuning and evaluation tools that mentions a
    // seed (defaults, fixed eval seeds): none is the suite's test seed.
    let seed = protocol()["test_seed"].as_u64().unwrap();
    let mut files: Vec<std::path::PathBuf> = Vec::new();
    for dir in ["tools", "python/bge"] {
        for e in std::fs::read_dir(repo(dir)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "py") {
                files.push(p);
            }
        }
    }
    assert!(files.len() > 10, "{files:?}");
    let mut seen = 0;
    for f in &files {
        for line in std::fs::read_to_string(f).unwrap().lines().filter(|l| l.to_lowercase().contains("seed")) {
            for tok in line.split(|c: char| !c.is_ascii_digit() && c != '_') {
                if let Ok(v) = tok.replace('_', "").parse::<u64>() {
                    seen += 1;
                    assert_ne!(v, seed, "{}: `{line}` uses the suite's test seed", f.display());
                }
            }
        }
    }
    assert!(seen > 10, "{seen} seed literals found");
}
