//! Every shipped level loads and matches SPEC §8; bad levels give the promised messages.

use crate::repo;
use bge::config::RewardFunc;
use bge::level::Level;
use std::path::Path;

#[test]
fn shipped_levels_match_spec_section_8() {
    let table = [
        ("exp1", 756765, false, false, 1, RewardFunc::Sparse, false),
        ("exp2", 756765, false, false, 1, RewardFunc::ShapedNaive, false),
        ("exp3", 934612, true, false, 3, RewardFunc::ShapedBudget, false),
        ("exp4", 467328, true, true, 3, RewardFunc::ShapedComplex, false),
        ("exp5", 115545, true, false, 1, RewardFunc::SparseStep, false),
        ("exp6", 433854, true, false, 3, RewardFunc::ShapedBudget, true),
    ];
    for (name, seed, randomise, domain, clutter, reward, curriculum) in table {
        let l = Level::load(repo(&format!("levels/{name}.ron"))).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(l.name, name);
        let c = &l.config;
        assert_eq!((c.seed, c.randomise, c.randomise_domain, c.clutter_items, c.reward_func), (seed, randomise, domain, clutter, reward), "{name}");
        assert_eq!(l.curriculum.is_some(), curriculum, "{name}");
        assert!(l.description.is_some(), "{name} says what it is");
        // The rest are SPEC §7's defaults.
        let d = bge::config::EnvConfig::default();
        assert_eq!((c.noops, c.agent_history_len, c.agent_act_repeat, c.max_timesteps), (d.noops, d.agent_history_len, d.agent_act_repeat, d.max_timesteps));
        let mut env = bge::env::Env::new(l).unwrap();
        env.reset(Some(0)).unwrap();
        env.step(0).unwrap();
    }
    let d = Level::load(repo("levels/default.ron")).unwrap();
    assert_eq!(d.config, bge::config::EnvConfig::default());
}

#[test]
fn static_levels_reuse_one_layout_and_random_ones_do_not() {
    let mut env = crate::env_for("levels/exp1.ron", &[]);
    env.reset(Some(1)).unwrap();
    let a = env.body_states();
    env.reset(Some(2)).unwrap();
    assert_eq!(a, env.body_states(), "exp1 reuses its layout whatever the episode seed");
    let mut env = crate::env_for("levels/exp3.ron", &[]);
    env.reset(Some(1)).unwrap();
    let a = env.body_states();
    env.reset(Some(2)).unwrap();
    assert_ne!(a, env.body_states());
}

fn err(text: &str) -> String {
    Level::parse(text, Path::new("bad.ron")).unwrap_err().to_string()
}

#[test]
fn bad_levels_name_file_line_column_and_key() {
    let e = err("(\n    name: \"x\",\n    config: (\n        clutter_itemz: 3,\n    ),\n)\n");
    assert!(e.starts_with("bad.ron:4:") && e.contains("clutter_itemz"), "{e}");
    let e = err("(\n    name: \"x\",\n    config: (\n        noops: \"many\",\n    ),\n)\n");
    assert!(e.starts_with("bad.ron:4:") && e.contains("noops"), "{e}");
    let e = err("(\n    name: \"x\",\n    config: (\n        agent_speed: -3.0,\n    ),\n)\n");
    assert!(e.starts_with("bad.ron:4:9: `agent_speed`") && e.contains("out of range"), "{e}");
    let e = err("(\n    name: \"x\",\n    config: (\n        clutter_items: 99,\n    ),\n)\n");
    assert!(e.starts_with("bad.ron:4:9: `clutter_items`") && e.contains("more clutter than fits"), "{e}");
    let e = err("(\n    name: \"x\",\n    config: (reward_func: dense),\n)\n");
    assert!(e.starts_with("bad.ron:3:") && e.contains("reward_func"), "{e}");
    let e = err(
        "(\n    name: \"x\",\n    config: (randomise: false, clutter_items: 0),\n    curriculum: (start_radius: 150, growth: 1, start_clutter: 0, clutter_every: 1),\n)\n",
    );
    assert!(e.contains("`curriculum`") && e.contains("randomise: true"), "{e}");
    let e = err(
        "(name: \"x\", config: (randomise: false, clutter_items: 0), layout: (gripper: (x: 900, y: 100), goal: (x: 300, y: 300), target: (x: 500, y: 500)))",
    );
    assert!(e.contains("`gripper`") && e.contains("outside the world"), "{e}");
    let e = err("(name: \"x\"");
    assert!(e.starts_with("bad.ron:1:"), "{e}");
    let e = Level::load(repo("levels/no_such.ron")).unwrap_err().to_string();
    assert!(e.contains("no_such.ron") && e.contains("cannot read"), "{e}");
}

#[test]
fn overrides_are_validated_too() {
    let l = Level::load(repo("levels/exp3.ron")).unwrap();
    let ov = vec![bge::config::parse_override("agent_act_repeat=0").unwrap()];
    let e = l.with_overrides(&ov).unwrap_err();
    assert_eq!(e.key, "agent_act_repeat");
}

#[test]
fn levels_round_trip_through_save() {
    let dir = crate::scratch("roundtrip");
    for f in ["levels/exp6.ron", "tests/levels/golden.ron", "levels/default.ron"] {
        let l = Level::load(repo(f)).unwrap();
        let out = dir.join("out.ron");
        l.save(&out).unwrap();
        assert_eq!(Level::load(&out).unwrap(), l, "{f}");
    }
}

#[test]
fn editor_saves_what_level_check_accepts_and_refuses_a_bad_layout() {
    use bge::editor::{Edit, Editor, Target};
    let dir = crate::scratch("editor");
    let mut e = Editor::new_from(&repo("levels/default.ron")).unwrap();
    assert!(e.is_dirty(), "a new level is unsaved");
    assert!(e.save().is_err(), "no file yet");
    e.apply(Edit::Set("randomise".into(), bge::config::Value::Bool(false))).unwrap();
    e.apply(Edit::Move(Target::Goal, 420.0, 380.0)).unwrap();
    e.apply(Edit::Rotate(Target::Gripper, 0.7)).unwrap();
    e.apply(Edit::DeleteClutter(3)).unwrap();
    let path = dir.join("new.ron");
    e.save_as(&path).unwrap();
    assert!(!e.is_dirty());
    let back = Level::load(&path).unwrap();
    assert_eq!(&back, e.level());
    assert_eq!(back.config.clutter_items, 9);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_bge")).args(["level", "check", path.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success());
    // Out of bounds: the save is refused and the file on disk is untouched.
    e.apply(Edit::Move(Target::Clutter(0), 950.0, 100.0)).unwrap();
    assert!(e.save().is_err());
    assert_eq!(Level::load(&path).unwrap(), back);
    assert!(e.is_dirty());
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|d| d.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 1, "no temp files left: {leftovers:?}");
}

#[test]
fn the_editor_places_the_bodies_of_a_seed_drawn_static_level_where_episodes_have_them() {
    // exp1 has no layout in its file: its bodies are drawn from its seed, the same for every
    // episode. The editor shows (and saves) exactly that layout.
    let e = bge::editor::Editor::open(&repo("levels/exp1.ron")).unwrap();
    assert!(!e.is_dirty());
    let l = e.level().layout.clone().expect("a layout to edit");
    let mut env = crate::env_for("levels/exp1.ron", &[]);
    env.reset(Some(3)).unwrap();
    let g = env.body_states().into_iter().find(|b| b.name == bge::sim::BodyId::Gripper).unwrap();
    assert_eq!([g.pose[0], g.pose[1]], [l.gripper.x, l.gripper.y], "the kinematic gripper sits where the layout puts it");
    let mut placed = crate::env_for("levels/exp1.ron", &[]);
    let mut level = e.level().clone();
    level.name = "exp1".into();
    let mut explicit = bge::env::Env::new(level).unwrap();
    placed.reset(Some(3)).unwrap();
    explicit.reset(Some(3)).unwrap();
    assert_eq!(placed.body_states(), explicit.body_states(), "the explicit layout gives the same episode");
}
