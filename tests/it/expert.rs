//! The privileged expert (`--policy expert`) and the state vector it shares the world with.

use crate::env_for;
use bge::sim::Outcome;

/// Runs the expert until the episode ends; returns the outcome and the steps.
fn run_expert(env: &mut bge::env::Env, seed: u64) -> (Outcome, u32) {
    env.reset(Some(seed)).unwrap();
    let mut expert = bge::policy::Expert::new();
    loop {
        let a = expert.action(env);
        let r = env.step(a.index() as i64).unwrap();
        if r.record.terminated || r.record.truncated {
            return (env.episode().outcome.unwrap(), r.info.steps);
        }
    }
}

#[test]
fn expert_solves_hand_made_levels() {
    // Under momentum (the reference scenarios' mode) the detour (go round the goal to its
    // far side, then push it back past the start) and the corner; under direct, the
    // straight push. The expert's direct-mode behaviour is weaker (docs/research-log.md; 0.92-1.00 on the shipped levels since the exact-state rollouts).
    for (level, control) in
        [("tests/levels/expert_detour.ron", "momentum"), ("tests/levels/push_straight.ron", "momentum"), ("tests/levels/push_straight.ron", "direct")]
    {
        let set = format!("gripper_control={control}");
        let mut env = env_for(level, &[&set, "max_timesteps=300"]);
        let (outcome, steps) = run_expert(&mut env, 0);
        assert_eq!(outcome, Outcome::Success, "{level} under {control}: {outcome:?} after {steps} steps");
    }
}

#[test]
fn expert_solves_the_static_levels_and_random_layouts_under_direct_control() {
    // Under `direct` a turn pivots in place and moves the mouth. Before the one-step look
    // at the turned pose, the reactive controller turned left and right in place until
    // exp1's and exp2's episode was truncated, and the expert went round the goal and back
    // in a 32-step cycle; with that look but the momentum loop memory and override margin,
    // 2 of these 16 exp3 episodes (`bge eval --seed 777`'s first 16) still cycled until
    // truncation (8 of the first 30).
    for level in ["levels/exp1.ron", "levels/exp2.ron"] {
        let mut env = env_for(level, &["gripper_control=direct"]);
        let (outcome, steps) = run_expert(&mut env, 0);
        assert_eq!(outcome, Outcome::Success, "{level} under direct: {outcome:?} after {steps} steps");
        let mut reactive = bge::policy::Expert::new();
        reactive.horizon = 0;
        env.reset(Some(0)).unwrap();
        let outcome = loop {
            let r = env.step(reactive.action(&env).index() as i64).unwrap();
            if r.record.terminated || r.record.truncated {
                break env.episode().outcome.unwrap();
            }
        };
        assert_eq!(outcome, Outcome::Success, "{level} under direct, the reactive controller alone");
    }
    let mut env = env_for("levels/exp3.ron", &["gripper_control=direct"]);
    let mut lost = Vec::new();
    for i in 0..16u64 {
        let (outcome, steps) = run_expert(&mut env, bge::util::episode_seed(777, i));
        if outcome != Outcome::Success {
            lost.push((i, outcome, steps));
        }
    }
    assert!(lost.len() <= 1, "exp3 under direct, episodes not solved: {lost:?}");
}

#[test]
fn expert_solves_seeded_random_layouts() {
    // exp3's task (random layouts, 3 clutter) under momentum: a regression floor over fixed
    // seeds, not a benchmark (the note gives the 200-episode rates of `bge eval --policy
    // expert`). Before the loop memory 9 of these 20 succeeded: episodes 3, 4, 6, 7, 8, 12
    // and 19 (among others) cycled through the same four states until truncation.
    let mut env = env_for("levels/exp3.ron", &[]);
    let mut lost = Vec::new();
    for i in 0..20u64 {
        let (outcome, steps) = run_expert(&mut env, bge::util::episode_seed(0, i));
        if outcome != Outcome::Success {
            lost.push((i, outcome, steps));
        }
    }
    assert!(lost.len() <= 1, "episodes not solved: {lost:?}");
}

#[test]
fn state_vector_agrees_with_body_states_and_its_layout() {
    let mut env = env_for("levels/exp3.ron", &[]);
    env.reset(Some(5)).unwrap();
    for a in [0, 0, 2, 0, 3, 1, 0] {
        env.step(a).unwrap();
    }
    let n = env.state_len();
    assert_eq!(n, bge::state::HEAD_FIELDS + bge::state::CLUTTER_FIELDS * 3);
    assert_eq!((bge::state::HEAD_FIELDS, bge::state::CLUTTER_FIELDS), (21, 12), "the layout in levels/README.md");
    let mut s = vec![f32::NAN; n];
    env.write_state(&mut s);
    let bodies = env.body_states();
    let g = &bodies[0];
    let (sin, cos) = g.pose[2].sin_cos();
    let local = |x: f32, y: f32| (cos * x + sin * y, -sin * x + cos * y);
    let close = |a: f32, b: f32, what: &str| assert!((a - b).abs() < 1e-4, "{what}: {a} vs {b}");
    let speed = env.config().agent_speed;
    let (vx, vy) = local(g.velocity[0], g.velocity[1]);
    close(s[0], vx / speed, "gripper vx");
    close(s[1], vy / speed, "gripper vy");
    close(s[2], g.velocity[2] / env.config().agent_ang_speed, "spin");
    close(s[3], g.pose[0] / 800.0, "gripper x");
    close(s[4], g.pose[1] / 800.0, "gripper y");
    close(s[5], cos, "heading cos");
    close(s[6], sin, "heading sin");
    let goal = &bodies[1];
    let (gx, gy) = local(goal.pose[0] - g.pose[0], goal.pose[1] - g.pose[1]);
    close(s[7], gx / 400.0, "goal x");
    close(s[8], gy / 400.0, "goal y");
    close(s[9], (goal.pose[2] - g.pose[2]).cos(), "goal cos");
    close(s[10], (goal.pose[2] - g.pose[2]).sin(), "goal sin");
    assert_eq!(s[13], if gx.abs() <= 400.0 && gy.abs() <= 400.0 { 1.0 } else { 0.0 });
    let snap = env.snapshot().unwrap();
    let (tx, ty) = local(snap.target.x - g.pose[0], snap.target.y - g.pose[1]);
    close(s[14], tx / 400.0, "target x");
    close(s[15], ty / 400.0, "target y");
    close(s[17], goal.pose[0] / 800.0, "goal world x");
    close(s[18], goal.pose[1] / 800.0, "goal world y");
    close(s[19], snap.target.x / 800.0, "target world x");
    close(s[20], snap.target.y / 800.0, "target world y");
    for (k, c) in bodies[2..].iter().enumerate() {
        let o = bge::state::HEAD_FIELDS + bge::state::CLUTTER_FIELDS * k;
        assert_eq!(s[o], 1.0, "clutter {k} present");
        let (cx, cy) = local(c.pose[0] - g.pose[0], c.pose[1] - g.pose[1]);
        close(s[o + 1], cx / 400.0, "clutter x");
        close(s[o + 2], cy / 400.0, "clutter y");
        close(s[o + 5], snap.clutter[k].half.x / 400.0, "clutter half width");
        let (cvx, cvy) = local(c.velocity[0], c.velocity[1]);
        close(s[o + 8], cvx / speed, "clutter vx");
        close(s[o + 9], cvy / speed, "clutter vy");
        close(s[o + 10], c.pose[0] / 800.0, "clutter world x");
        close(s[o + 11], c.pose[1] / 800.0, "clutter world y");
    }
    // Fewer clutter items than slots: the rest are zero, mask included.
    let mut env = env_for("levels/exp6.ron", &[]);
    env.reset(Some(1)).unwrap();
    let mut s = vec![f32::NAN; env.state_len()];
    env.write_state(&mut s);
    let present = env.snapshot().unwrap().clutter.len();
    assert!(present < 3, "the curriculum starts with fewer clutter items");
    assert!(s[bge::state::HEAD_FIELDS + bge::state::CLUTTER_FIELDS * present..].iter().all(|v| *v == 0.0));
}

#[test]
fn state_only_envs_skip_the_raster_and_run_the_same_episode() {
    let mut a = env_for("levels/exp3.ron", &[]);
    let mut b = env_for("levels/exp3.ron", &[]);
    b.set_pixels(false);
    a.reset(Some(3)).unwrap();
    b.reset(Some(3)).unwrap();
    assert!(b.observation().iter().all(|v| *v == 0), "no frame was rendered");
    let (mut ea, mut eb) = (bge::policy::Expert::new(), bge::policy::Expert::new());
    for _ in 0..40 {
        let act = ea.action(&a);
        assert_eq!(act, eb.action(&b));
        let (ra, rb) = (a.step(act.index() as i64).unwrap(), b.step(act.index() as i64).unwrap());
        assert_eq!(ra, rb);
        if ra.record.terminated || ra.record.truncated {
            break;
        }
    }
    assert_eq!(a.body_states(), b.body_states());
}

#[test]
fn eval_tables_carry_the_expert_next_to_random() {
    let out = crate::cli::bge(&["eval", "levels/exp1.ron", "--episodes", "4", "--jobs", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let header = text.lines().find(|l| l.starts_with("| metric |")).unwrap_or_default();
    assert_eq!(header, "| metric | random | expert |");
}

#[test]
fn restored_snapshots_continue_like_the_original() {
    // The planner's scratch physics: bodies restored from a snapshot follow the original
    // episode closely under the same actions (contact caches start empty, so not bit for bit).
    let mut env = env_for("levels/exp3.ron", &[]);
    env.reset(Some(11)).unwrap();
    let mut expert = bge::policy::Expert::new();
    expert.horizon = 0;
    for _ in 0..30 {
        let a = expert.action(&env);
        env.step(a.index() as i64).unwrap();
    }
    let snap = env.snapshot().unwrap();
    let mut scratch = env_for("levels/exp3.ron", &["max_timesteps=100000"]);
    scratch.restore(&snap, env.friction_coeff());
    assert_eq!(scratch.snapshot().unwrap().goal.pos, snap.goal.pos);
    let mut worst: f32 = 0.0;
    for t in 0..20 {
        let a = expert.action(&env);
        let (r1, r2) = (env.step(a.index() as i64).unwrap(), scratch.step(a.index() as i64).unwrap());
        let (s1, s2) = (env.snapshot().unwrap(), scratch.snapshot().unwrap());
        worst = worst.max((s1.gripper.pos - s2.gripper.pos).length()).max((s1.goal.pos - s2.goal.pos).length());
        println!("step {t}: gripper {:?} vs {:?}, goal {:?} vs {:?}", s1.gripper.pos, s2.gripper.pos, s1.goal.pos, s2.goal.pos);
        if r1.record.terminated || r2.record.terminated {
            break;
        }
    }
    assert!(worst < 5.0, "the restored episode drifted {worst} px");
}

#[test]
fn expert_scores_are_deterministic_and_rank_its_choice_near_the_top() {
    // The scores a soft-target student would learn from: finite, the same for the same
    // state, and (from a fresh expert, away from a quick success) the action the expert
    // takes scores within the override margin of the best.
    let mut env = env_for("levels/exp3.ron", &[]);
    env.reset(Some(bge::util::episode_seed(0, 5))).unwrap();
    for step in 0..12 {
        let mut e = bge::policy::Expert::new();
        let s1 = e.scores(&env);
        let s2 = bge::policy::Expert::new().scores(&env);
        assert_eq!(s1.map(f32::to_bits), s2.map(f32::to_bits), "step {step}");
        assert!(s1.iter().all(|v| v.is_finite()), "step {step}: {s1:?}");
        let best = s1.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let a = e.action(&env);
        if best < 90_000.0 - 10_000.0 {
            assert!(s1[a.index() as usize] >= best - 40.0 - 1e-3, "step {step}: took {a:?} with scores {s1:?}");
        }
        env.step(a.index() as i64).unwrap();
    }
}

#[test]
fn a_flat_snapshot_restores_the_same_episode_anywhere() {
    use bge::vector::{Autoreset, StepOut, VectorEnv};
    let level = bge::level::Level::load("levels/exp3.ron").unwrap();
    let mut vec = VectorEnv::new(&level, 3, 1, Autoreset::SameStep, bge::env::CurriculumMode::Final).unwrap();
    let n = vec.obs_len();
    let mut obs = vec![0u8; 3 * n];
    vec.reset(&[Some(5), Some(6), Some(7)], &mut obs).unwrap();
    let step = |vec: &mut VectorEnv, obs: &mut Vec<u8>, a: [i64; 3]| -> [f32; 3] {
        let (mut r, mut te, mut tr) = ([0.0f32; 3], [false; 3], [false; 3]);
        vec.step(&a, StepOut { obs, rewards: &mut r, terminated: &mut te, truncated: &mut tr, final_obs: None }).unwrap();
        r
    };
    for t in 0..12 {
        step(&mut vec, &mut obs, [t % 4, 0, 1]);
    }
    // Env 0's state, mid-episode and moving, restored into envs 1 and 2.
    let d = vec.snapshot_len();
    let mut snaps = vec![0.0f32; 3 * d];
    vec.write_snapshots(&mut snaps);
    let row = snaps[..d].to_vec();
    let (snap, friction) = bge::state::Snapshot::from_flat(&row, 3).unwrap();
    let mut again = vec![0.0f32; d];
    snap.write_flat(friction, &mut again);
    assert_eq!(again, row, "write_flat ∘ from_flat is the identity");
    assert!(snap.gripper.vel.length() > 1.0, "the snapshot is of a moving gripper");
    vec.restore(1, &row, &mut obs).unwrap();
    vec.restore(2, &row, &mut obs).unwrap();
    assert_eq!(&obs[n..2 * n], &obs[2 * n..], "the same snapshot gives the same observation");
    let sl = vec.state_len();
    let mut states = vec![0.0f32; 3 * sl];
    vec.write_states(&mut states);
    for (a, b) in states[..sl].iter().zip(&states[sl..2 * sl]) {
        assert!((a - b).abs() < 1e-4, "the restored state is the snapshot's: {a} vs {b}");
    }
    assert_eq!(vec.env(1).episode().steps, 0, "a restore starts an episode");
    // From there, the same actions give the same episode, bit for bit.
    for t in 0..40 {
        let r = step(&mut vec, &mut obs, [0, t % 4, t % 4]);
        vec.write_states(&mut states);
        assert_eq!(states[sl..2 * sl], states[2 * sl..], "step {t}");
        assert_eq!(r[1].to_bits(), r[2].to_bits());
    }
    // A hostile row changes nothing and says what is wrong.
    vec.write_states(&mut states);
    let before = states.clone();
    let mut bad = row.clone();
    bad[0] = f32::NAN;
    let e = vec.restore(1, &bad, &mut obs).unwrap_err().to_string();
    assert!(e.contains("value 0 (x) is NaN"), "{e}");
    bad = row.clone();
    bad[9] = 5000.0;
    let e = vec.restore(1, &bad, &mut obs).unwrap_err().to_string();
    assert!(e.contains("value 9 (y) is 5000"), "{e}");
    let e = vec.restore(1, &row[..d - 1], &mut obs).unwrap_err().to_string();
    assert!(e.contains(&format!("has {d} values, found {}", d - 1)), "{e}");
    let e = vec.restore(7, &row, &mut obs).unwrap_err().to_string();
    assert!(e.contains("no environment 7"), "{e}");
    vec.write_states(&mut states);
    assert_eq!(states, before);
}

/// The index column of a state-vector doc table: the first cell of each row after the
/// `| index | value |` header, up to the table's end (a slot row's `…` tail cut off).
fn doc_table_indices(text: &str, what: &str) -> Vec<String> {
    let mut lines = text.lines().map(|l| l.trim_start_matches("///").trim());
    assert!(lines.any(|l| l == "| index | value |"), "{what}: no `| index | value |` table");
    lines
        .skip(1)
        .take_while(|l| l.starts_with('|'))
        .map(|l| l.trim_matches('|').split('|').next().unwrap().trim().split(" …").next().unwrap().trim().to_string())
        .collect()
}

#[test]
fn state_layout_is_one_table_and_the_doc_tables_follow_it() {
    use bge::state::{CLUTTER_FIELDS, HEAD_FIELDS, HEAD_LAYOUT, SLOT_LAYOUT, doc_index_column};
    // The fields tile the head and the slot without gaps or overlaps.
    for (fields, len) in [(&HEAD_LAYOUT[..], HEAD_FIELDS), (&SLOT_LAYOUT[..], CLUTTER_FIELDS)] {
        let mut next = 0;
        for f in fields {
            assert_eq!(f.start, next, "{} starts at {}, the previous field ends at {next}", f.name, f.start);
            assert!(f.len > 0, "{} is empty", f.name);
            next += f.len;
        }
        assert_eq!(next, len);
    }
    let want = doc_index_column();
    for file in ["src/state.rs", "levels/README.md"] {
        let text = std::fs::read_to_string(crate::repo(file)).unwrap();
        assert_eq!(doc_table_indices(&text, file), want, "{file}'s state table rows against bge::state::HEAD_LAYOUT / SLOT_LAYOUT");
    }
}
