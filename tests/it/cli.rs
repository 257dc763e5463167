//! The command line at the process boundary.

use crate::repo;
use std::process::{Command, Output};

pub fn bge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bge")).args(args).current_dir(repo("")).output().expect("run bge")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn eval_prints_the_table_and_writes_json_and_csv() {
    let dir = crate::scratch("cli-eval");
    let json = dir.join("r.json");
    let csv = dir.join("r.csv");
    let o =
        bge(&["eval", "levels/exp5.ron", "--episodes", "6", "--seed", "2", "--jobs", "2", "--json", json.to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    for row in ["| metric | random |", "| reward |", "| length |", "| efficiency |", "| success rate |", "| failure rate |", "| truncation rate |"] {
        assert!(out.contains(row), "missing {row} in\n{out}");
    }
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(j["agents"][0]["episodes"].as_array().unwrap().len(), 6);
    assert_eq!(j["level"], "exp5");
    let c = std::fs::read_to_string(&csv).unwrap();
    assert!(c.starts_with("agent,episodes,mean_reward"), "{c}");
    let agents: Vec<&str> = c.lines().skip(1).map(|l| l.split(',').next().unwrap_or("")).collect();
    assert_eq!(agents, ["random", "expert"], "a row per agent, the expert's reference included");
    // The same run with other --jobs prints the same table.
    let o2 = bge(&["eval", "levels/exp5.ron", "--episodes", "6", "--seed", "2", "--jobs", "1", "--batch", "1"]);
    assert_eq!(text(&o2).0, out);
}

#[test]
fn eval_with_models_has_a_column_per_agent() {
    let o = bge(&[
        "eval",
        "levels/exp3.ron",
        "--episodes",
        "4",
        "--policy",
        "tests/fixtures/ppo_gray.onnx",
        "--policy",
        "tests/fixtures/dqn_gray.onnx",
        "--any-level",
    ]);
    let (out, err) = text(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("| metric | ppo_gray | dqn_gray | expert | random |"), "{out}");
}

#[test]
fn bad_input_gives_clear_errors_and_exit_codes() {
    let o = bge(&["eval", "levels/nope.ron"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).1.contains("levels/nope.ron: cannot read the level"), "{}", text(&o).1);
    let o = bge(&["eval", "levels/exp3.ron", "--set", "agent_act_repeat=0"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).1.contains("`agent_act_repeat`"), "{}", text(&o).1);
    let o = bge(&["eval", "levels/exp3.ron", "--policy", "tests/fixtures/wrong_shape.onnx", "--episodes", "1"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).1.contains("[batch, C, 84, 84]"), "{}", text(&o).1);
    let o = bge(&["eval", "--episodes", "x"]);
    assert_eq!(o.status.code(), Some(2));
    let o = bge(&["level", "check", "levels/exp1.ron", "tests/levels/golden.ron"]);
    assert!(o.status.success());
    let dir = crate::scratch("cli-bad-level");
    let bad = dir.join("bad.ron");
    std::fs::write(&bad, "(\n  name: \"b\",\n  config: (max_timesteps: 0),\n)\n").unwrap();
    let o = bge(&["level", "check", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = text(&o).1;
    assert!(err.contains("bad.ron:3:12: `max_timesteps`"), "{err}");
}

#[test]
fn obs_writes_what_the_agent_sees() {
    let dir = crate::scratch("cli-obs");
    let o = bge(&["obs", "levels/exp3.ron", "--seed", "1", "--out", dir.to_str().unwrap(), "--steps", "3", "--scale", "1"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let full = crate::load_png(&dir.join("full.png")).unwrap();
    assert_eq!((full.0, full.1), (800, 800));
    for k in 0..4 {
        let f = crate::load_png(&dir.join(format!("obs_{k}.png"))).unwrap();
        assert_eq!((f.0, f.1), (84, 84));
    }
}

#[test]
fn fuzz_targets_run_clean_on_their_corpus() {
    // The CI-sized run of each fuzz target over its committed corpus (tests/fuzz/TARGET);
    // the note gives the million-input runs. Seed 1 of `mcap` reproduces the input that
    // once aborted the process (a garbage record length inside a chunk asked for 7 EB).
    for target in ["level", "set", "mcap", "onnx"] {
        let o = bge(&["fuzz", target, "--execs", "3000", "--seed", "1", "--crashes", "target-fuzz-crashes"]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{target}: {out}{}", String::from_utf8_lossy(&o.stderr));
        assert!(out.contains("3000 execs") && out.contains(" 0 panics"), "{target}: {out}");
    }
}

#[test]
fn fuzz_crash_inputs_stay_fixed() {
    // Every input a fuzz run ever crashed on (tests/fuzz/crashes/TARGET): a panic in the
    // mcap crate's attachment parsing, and two models that aborted the process in tract
    // (a graph output no node produces; a `pads` of three values for two axes). Replayed
    // through the backend too, so an abort fails this test.
    for target in ["mcap", "onnx"] {
        let dir = crate::repo(&format!("tests/fuzz/crashes/{target}"));
        let mut files: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path().display().to_string()).collect();
        files.sort();
        assert!(!files.is_empty());
        let mut args = vec!["fuzz", target, "--replay"];
        args.extend(files.iter().map(|s| s.as_str()));
        let o = bge(&args);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success() && !out.contains("PANIC"), "{target}: {:?} {out}{}", o.status, String::from_utf8_lossy(&o.stderr));
        assert_eq!(out.matches("rejected").count(), files.len(), "{out}");
    }
}

#[test]
fn random_play_keeps_every_invariant() {
    // Every shipped level, both control modes, with and without domain randomisation.
    let o = bge(&["soak", "--steps", "24000", "--jobs", "2"]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.contains("every invariant held"), "{out}{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn bad_counts_and_special_files_are_clean_errors() {
    for (args, want) in [
        (&["eval", "levels/exp3.ron", "--episodes", "18446744073709551615"][..], "not in 1..=10000000"),
        (&["eval", "levels/exp3.ron", "--episodes", "2", "--batch", "100000"][..], "not in 1..=4096"),
        (&["eval", "levels/exp3.ron", "--jobs", "0"][..], "not in 1..=1024"),
        (&["level", "check", "/dev/zero"][..], "not a regular file"),
        (&["verify", "/dev/zero"][..], "not a regular file"),
        (&["model", "info", "/dev/zero"][..], "not a regular file"),
        (&["eval", "levels/exp3.ron", "--set", "max_timesteps=-3"][..], "--set max_timesteps=-3"),
    ] {
        let o = bge(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(matches!(o.status.code(), Some(1) | Some(2)), "{args:?}: {:?} {err}", o.status);
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
