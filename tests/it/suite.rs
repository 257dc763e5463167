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
        "eval",
        "levels/exp2.ron",
        "--policy",
        "models/exp3_distilled.onnx",
        "--any-level",
        "--episodes",
        &episodes,
        "--seed",
        &seed,
        "--json",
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
    // A model that cannot be read, or no inference backend, is an error of the run, not a
    // cell that does not fit.
    let o = bge(&["suite", "--policy", "models/no-such-model.onnx", "--quick", "--only", "Exp II"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no-such-model.onnx") && !String::from_utf8_lossy(&o.stdout).contains("does not fit"), "{err}");
    let o = Command::new(env!("CARGO_BIN_EXE_bge"))
        .args(["suite", "--policy", "tests/fixtures/ppo_gray.onnx", "--quick", "--only", "Exp II"])
        .current_dir(repo(""))
        .env_remove("ORT_DYLIB_PATH")
        .env_remove("BGE_ORT_DYLIB")
        .output()
        .unwrap();
    if cfg!(not(feature = "tract")) {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(err.contains("inference backend"), "{err}");
    }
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
    let mut dirs: Vec<std::path::PathBuf> = ["tools", "python/bge", "research"].iter().map(|d| repo(d)).collect();
    while let Some(dir) = dirs.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                dirs.push(p);
            } else if p.extension().is_some_and(|x| x == "py") {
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

/// Rows of README.md's results that CI plays (a fixed layout the published PPO solved, and
/// random layouts with domain randomisation): about an eighth of the table's episodes, so
/// that the test takes a minute, not six. `BGE_README_FULL=1` plays the whole block.
const README_ROWS: [&str; 2] = ["Exp II", "Exp IV"];

#[test]
fn the_readme_results_are_what_the_suite_prints() {
    // README.md's results block names its command in its opening comment; the block is that
    // command's stdout, byte for byte (at --quick sizes; the full protocol is the same
    // command without --quick). CI plays README_ROWS of it and checks the header, the
    // table's head and those rows (and their notes) against the block.
    let readme = std::fs::read_to_string(repo("README.md")).unwrap();
    let begin = "<!-- bge suite results: ";
    let start = readme.find(begin).expect("README.md has a `<!-- bge suite results: COMMAND -->` block");
    let (command, rest) = readme[start + begin.len()..].split_once(" -->\n").unwrap();
    let (shown, _) = rest.split_once("<!-- end of bge suite results -->").expect("the block's end marker");
    let mut args: Vec<&str> = command.strip_prefix("bge ").expect("the command is a bge command").split_whitespace().collect();
    assert_eq!(args.first(), Some(&"suite"), "{command}");
    assert!(args.contains(&"--quick") && !args.contains(&"--only"), "the README shows the whole suite at --quick sizes: {command}");
    let full = std::env::var_os("BGE_README_FULL").is_some();
    let expected = if full {
        shown.to_string()
    } else {
        for r in README_ROWS {
            args.extend(["--only", r]);
        }
        // The header and the table's head, then the rows (and notes) of README_ROWS.
        let ours =
            |line: &str| README_ROWS.iter().any(|r| line.starts_with(&format!("| {r} |")) || (line.starts_with("- ") && line.contains(&format!(" on {r}: "))));
        let lines: Vec<&str> = shown.lines().collect();
        let head = lines.iter().position(|l| l.starts_with("|---")).expect("the block has a table") + 1;
        let mut e: String = lines[..head].iter().map(|l| format!("{l}\n")).collect();
        let picked: Vec<&&str> = lines[head..].iter().filter(|l| ours(l)).collect();
        assert!(picked.len() >= README_ROWS.len(), "README.md's table has the rows {README_ROWS:?}: {shown}");
        for l in picked.iter().filter(|l| l.starts_with('|')) {
            e += &format!("{l}\n");
        }
        let notes: Vec<&&&str> = picked.iter().filter(|l| l.starts_with("- ")).collect();
        if !notes.is_empty() {
            e += "\n";
            for l in notes {
                e += &format!("{l}\n");
            }
        }
        e
    };
    let o = bge(&args);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("| expert |") && out.contains("| random |") && out.contains(" [0."), "{out}");
    assert_eq!(out, expected, "README.md's results are not what `{command}` prints now: paste its output into the block");
}

/// The elements `<TAG …>` of an SVG text, each as its attributes and the text up to its
/// closing tag (trimmed; empty for a self-closing element).
fn svg_elements(svg: &str, tag: &str) -> Vec<(std::collections::HashMap<String, String>, String)> {
    let open = format!("<{tag} ");
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find(&open) {
        rest = &rest[i + open.len()..];
        let end = rest.find('>').unwrap();
        let (head, self_closing) = (&rest[..end], rest[..end].ends_with('/'));
        let mut attrs = std::collections::HashMap::new();
        for part in head.split("\" ") {
            if let Some((k, v)) = part.trim().split_once("=\"") {
                attrs.insert(k.to_string(), v.trim_end_matches(['"', '/']).trim_end_matches('"').to_string());
            }
        }
        let body = if self_closing { String::new() } else { rest[end + 1..rest.find(&format!("</{tag}>")).unwrap()].trim().to_string() };
        out.push((attrs, body));
        rest = &rest[end..];
    }
    out
}

fn num(a: &std::collections::HashMap<String, String>, k: &str) -> f64 {
    a[k].parse().unwrap_or_else(|_| panic!("{k}={}", a[k]))
}

#[test]
fn the_report_draws_every_cell_in_its_charts() {
    let dir = crate::scratch("suite-charts");
    let report = dir.join("report");
    // A policy that does not fit (RGB on gray levels), one that wins Exp II and loses Exp III,
    // the expert and random.
    let o = bge(&[
        "suite",
        "--policy",
        "tests/fixtures/ppo_rgb.onnx",
        "--policy",
        "models/exp2_distilled.onnx",
        "--quick",
        "--only",
        "Exp II",
        "--only",
        "Exp III",
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&report.join("report.json"));
    let agents: Vec<String> = r["agents"].as_array().unwrap().iter().map(|a| a.as_str().unwrap().to_string()).collect();
    let rows = r["rows"].as_array().unwrap();
    let cells = |k: usize| rows.iter().map(move |row| &row["cells"][k]);
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    for chart in ["success.svg", "outcomes.svg", "lengths.svg"] {
        assert!(md.contains(&format!("]({chart})")), "report.md shows {chart}");
    }

    // success.svg: the legend names each agent's colour; one bar per played cell of that
    // colour, as wide as its success rate on the x axis (0.0 … 1.0 labels); a "does not fit"
    // note per cell that was not played.
    let svg = std::fs::read_to_string(report.join("success.svg")).unwrap();
    let texts = svg_elements(&svg, "text");
    let x_of = |label: &str| texts.iter().filter(|(_, t)| t == label).map(|(a, _)| num(a, "x")).next_back().unwrap_or_else(|| panic!("no x label {label}"));
    let (x0, x1) = (x_of("0.0"), x_of("1.0"));
    assert!(x1 - x0 > 300.0, "{x0} {x1}");
    let rects = svg_elements(&svg, "rect");
    let legend: Vec<String> = rects.iter().filter(|(a, _)| a["y"] == "56").map(|(a, _)| a["fill"].clone()).collect();
    assert_eq!(legend.len(), agents.len() + 1, "a swatch per agent and the published tick: {legend:?}");
    for (k, agent) in agents.iter().enumerate() {
        let bars: Vec<f64> = rects.iter().filter(|(a, _)| a["fill"] == legend[k] && a["y"] != "56").map(|(a, _)| num(a, "width")).collect();
        let rates: Vec<f64> = cells(k).filter(|c| c["status"] == "played").map(|c| c["report"]["metrics"]["success_rate"].as_f64().unwrap()).collect();
        assert_eq!(bars.len(), rates.len(), "{agent}: one bar per played cell");
        for (w, rate) in bars.iter().zip(&rates) {
            assert!((w - rate * (x1 - x0)).abs() <= 1.0, "{agent}: a bar {w} px wide for a rate of {rate}");
        }
    }
    assert!(cells(0).all(|c| c["status"] == "does_not_fit"), "ppo_rgb fits no gray level");
    assert!(cells(1).any(|c| c["report"]["metrics"]["success_rate"] == 1.0) && cells(1).any(|c| c["report"]["metrics"]["success_rate"] == 0.0));
    assert_eq!(texts.iter().filter(|(_, t)| t == "does not fit").count(), rows.len(), "one note per cell not played");
    // The published rates: a tick each (Exp II: PPO 1.00; Exp III: DQN 0.22 and PPO 0.00).
    assert_eq!(texts.iter().filter(|(_, t)| t.starts_with("published ")).count(), 3);

    // outcomes.svg: for each kind of ending, a segment in every played cell where it
    // happened, its width the share of that cell's episodes.
    let svg = std::fs::read_to_string(report.join("outcomes.svg")).unwrap();
    let texts = svg_elements(&svg, "text");
    let rects = svg_elements(&svg, "rect");
    let swatches: Vec<&std::collections::HashMap<String, String>> = rects.iter().filter(|(a, _)| a["y"] == "56").map(|(a, _)| a).collect();
    let kinds: Vec<&str> = ["success", "goal out", "clutter out", "gripper out", "truncation"].into_iter().collect();
    for kind in &kinds {
        // The legend's label sits right of its swatch.
        let label = texts.iter().find(|(_, t)| t == kind).unwrap_or_else(|| panic!("no legend entry {kind}"));
        let swatch = swatches.iter().filter(|s| num(s, "x") < num(&label.0, "x")).max_by(|a, b| num(a, "x").total_cmp(&num(b, "x"))).unwrap();
        let colour = &swatch["fill"];
        let ends = |e: &serde_json::Value| match (e["outcome"].as_str().unwrap(), e["left_world"].as_str()) {
            ("success", _) => "success",
            ("truncated", _) => "truncation",
            (_, Some("goal")) => "goal out",
            (_, Some("gripper")) => "gripper out",
            (_, Some(c)) if c.starts_with("clutter") => "clutter out",
            other => panic!("{other:?}"),
        };
        let shares: Vec<f64> = (0..agents.len())
            .flat_map(|k| cells(k).filter(|c| c["status"] == "played").collect::<Vec<_>>())
            .map(|c| {
                let eps = c["report"]["episodes"].as_array().unwrap();
                eps.iter().filter(|e| ends(e) == *kind).count() as f64 / eps.len() as f64
            })
            .filter(|s| *s > 0.0)
            .collect();
        let segs: Vec<f64> = rects.iter().filter(|(a, _)| &a["fill"] == colour && a["y"] != "56").map(|(a, _)| num(a, "width")).collect();
        assert_eq!(segs.len(), shares.len(), "{kind}: a segment per cell where it happened");
        let (drawn, want) = (segs.iter().sum::<f64>(), shares.iter().sum::<f64>() * (x1 - x0));
        assert!((drawn - want).abs() <= segs.len() as f64 + 0.5, "{kind}: {drawn} px drawn for {want}");
    }

    // lengths.svg: a panel per experiment, and in it a histogram line per played cell, of its agent's colour.
    let svg = std::fs::read_to_string(report.join("lengths.svg")).unwrap();
    let lines = svg_elements(&svg, "polyline");
    for row in rows {
        assert!(svg_elements(&svg, "text").iter().any(|(_, t)| t == row["name"].as_str().unwrap()), "a panel titled {}", row["name"]);
    }
    for (k, agent) in agents.iter().enumerate() {
        let colour = &legend[k];
        let drawn = lines.iter().filter(|(a, _)| &a["stroke"] == colour && a["stroke-width"] == "2").count();
        assert_eq!(drawn, cells(k).filter(|c| c["status"] == "played").count(), "{agent}: a line per played cell");
    }
}
