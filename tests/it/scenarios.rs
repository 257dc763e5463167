//! Hand-made levels whose outcome is known: success, failure, truncation; control modes;
//! ground friction; the reward at the process level.

use crate::env_for;
use bge::sim::{LeftWorld, Outcome};

#[test]
fn driving_straight_pushes_the_goal_onto_the_target() {
    let mut env = env_for("tests/levels/push_straight.ron", &[]);
    let info = env.reset(Some(0)).unwrap();
    assert!((info.d_gt - 200.0).abs() < 1e-3, "{info:?}");
    let mut last = None;
    for step in 1..=100 {
        let r = env.step(0).unwrap();
        if r.record.terminated || r.record.truncated {
            last = Some((step, r));
            break;
        }
        assert_eq!(r.record.reward, 0.0, "sparse pays nothing before the end");
    }
    let (step, r) = last.expect("the episode ended");
    assert!(r.record.terminated && !r.record.truncated);
    assert!(r.info.is_success, "{:?}", r.info);
    assert_eq!(r.record.reward, 1.0, "sparse success is +1");
    assert!(r.info.d_gt <= 30.0);
    // 100 px to reach the goal, then 170 px of pushing, at 24 px per step.
    assert!((10..=14).contains(&step), "success at step {step}");
    assert_eq!(env.episode().outcome, Some(Outcome::Success));
    assert!(env.step(0).is_err(), "stepping a finished episode is an error");
}

#[test]
fn shaped_reward_pays_100_on_the_same_success() {
    let mut env = env_for("tests/levels/push_straight.ron", &["reward_func=shaped_budget"]);
    env.reset(Some(0)).unwrap();
    let mut total = 0.0;
    loop {
        let r = env.step(0).unwrap();
        total += r.record.reward;
        if r.record.terminated {
            assert_eq!(r.record.reward, 100.0);
            break;
        }
        assert!(r.record.reward >= 0.0, "shaped_budget never pays below 0 before the end");
    }
    // The budget pays at most 100 for progress before the final +100.
    assert!(total > 100.0 && total <= 200.0 + 1e-3, "{total}");
}

#[test]
fn backing_out_of_the_world_fails_at_the_fifth_step() {
    let mut env = env_for("tests/levels/back_out.ron", &[]);
    env.reset(Some(0)).unwrap();
    for step in 1..=4 {
        let r = env.step(1).unwrap();
        assert!(!r.record.terminated && !r.record.truncated, "ended early at step {step}");
    }
    let r = env.step(1).unwrap();
    assert!(r.record.terminated && !r.record.truncated);
    assert!(r.info.failure && !r.info.is_success);
    assert_eq!(r.info.left_world, Some(LeftWorld::Gripper));
    assert_eq!(r.record.reward, -100.0);
    // The step stopped at the frame the gripper's centre crossed x = 0: 100 px at 6 px per
    // frame is 17 frames, the 1st frame of the 5th step.
    assert_eq!(r.info.frames, 17, "{:?}", r.info);
}

#[test]
fn turning_in_place_truncates_at_max_timesteps() {
    let mut env = env_for("tests/levels/spin.ron", &[]);
    env.reset(Some(0)).unwrap();
    let mut n = 0;
    loop {
        let r = env.step(2).unwrap();
        n += 1;
        assert_eq!(r.record.reward, -1.0, "sparse_step pays -1 per step");
        if r.record.truncated {
            assert!(!r.record.terminated);
            break;
        }
        assert!(n < 25);
    }
    assert_eq!(n, 25);
    assert_eq!(env.episode().outcome, Some(Outcome::Truncated));
}

#[test]
fn momentum_turns_keep_drifting_direct_turns_do_not() {
    // Forward once, then turn: under momentum the gripper keeps moving; under direct it stops.
    for (mode, should_move) in [("momentum", true), ("direct", false)] {
        let mut env = env_for("tests/levels/spin.ron", &[&format!("gripper_control={mode}")]);
        env.reset(Some(0)).unwrap();
        env.step(0).unwrap();
        let before = env.body_states()[0].pose;
        env.step(3).unwrap();
        let after = env.body_states()[0].pose;
        let moved = ((after[0] - before[0]).powi(2) + (after[1] - before[1]).powi(2)).sqrt();
        assert_eq!(moved > 20.0, should_move, "{mode}: moved {moved}");
        assert!((after[2] - before[2]).abs() > 0.3, "{mode}: it turned");
        // Momentum keeps the spin after a move; direct does not.
        env.step(0).unwrap();
        let spin = env.body_states()[0].velocity[2];
        assert_eq!(spin != 0.0, should_move, "{mode}: spin {spin}");
    }
}

#[test]
fn invalid_actions_are_errors_not_clamps() {
    let mut env = env_for("tests/levels/spin.ron", &[]);
    env.reset(Some(0)).unwrap();
    for a in [-1, 4, 99] {
        let e = env.step(a).unwrap_err().to_string();
        assert!(e.contains(&format!("invalid action {a}")), "{e}");
    }
    // The episode is untouched by the refusals.
    assert_eq!(env.episode().steps, 0);
}

#[test]
fn ground_friction_stops_a_pushed_goal() {
    let mu = 0.3f32;
    let mut env = env_for("tests/levels/friction.ron", &[]);
    env.reset(Some(0)).unwrap();
    for _ in 0..3 {
        env.step(0).unwrap();
    }
    // Turn in place; the goal coasts and friction must stop it within v²/(2µg) (+ a frame).
    env.step(2).unwrap();
    let s = env.body_states();
    let v0 = (s[1].velocity[0].powi(2) + s[1].velocity[1].powi(2)).sqrt();
    let x0 = s[1].pose[0];
    assert!(v0 > 50.0, "the goal was pushed: v = {v0}");
    for _ in 0..40 {
        if env.needs_reset() {
            break;
        }
        env.step(2).unwrap();
    }
    assert!(!env.needs_reset());
    let s = env.body_states();
    let v = (s[1].velocity[0].powi(2) + s[1].velocity[1].powi(2)).sqrt();
    assert_eq!(v, 0.0, "friction stopped the goal");
    let travelled = s[1].pose[0] - x0;
    let bound = v0 * v0 / (2.0 * mu * 981.0) + v0 / 50.0;
    assert!(travelled > 0.0 && travelled <= bound, "{travelled} > {bound}");
}

#[test]
fn curriculum_starts_small_and_reports_in_info() {
    let mut env = env_for("levels/exp6.ron", &[]);
    let info = env.reset(Some(1)).unwrap();
    let c = info.curriculum.expect("exp6 has a curriculum");
    assert_eq!(c.radius, 150.0);
    assert_eq!(c.clutter, 0);
    assert_eq!(info.clutter_items, 0);
    assert!(info.d_gt <= 150.0 && info.d_gg <= 150.0 + 1e-3, "{info:?}");
    // The final stage, as evaluation uses it, has everything.
    env.set_curriculum_mode(bge::env::CurriculumMode::Final);
    let info = env.reset(Some(1)).unwrap();
    assert_eq!(info.clutter_items, 3);
}

#[test]
fn curriculum_radius_and_clutter_follow_the_successes() {
    // The expert drives exp6 in its training mode: every success grows the radius by 15 px
    // and every 10th adds a clutter item; a failure or truncation changes nothing.
    let mut env = env_for("levels/exp6.ron", &[]);
    let mut expert = bge::policy::Expert::new();
    let mut wins = 0u32;
    for ep in 0..12u64 {
        let info = env.reset(Some(100 + ep)).unwrap();
        let c = info.curriculum.expect("exp6 has a curriculum");
        assert_eq!(c.successes, wins, "episode {ep}");
        assert_eq!(c.radius, 150.0 + 15.0 * wins as f32, "episode {ep}");
        assert_eq!(c.clutter, wins / 10, "episode {ep}");
        assert_eq!(info.clutter_items, wins / 10, "episode {ep}: the spawned clutter is the stage's");
        loop {
            let r = env.step(expert.action(&env).index() as i64).unwrap();
            if r.record.terminated || r.record.truncated {
                wins += r.info.is_success as u32;
                break;
            }
        }
    }
    assert!(wins >= 10, "the expert should win most of these early stages, won {wins} of 12");
}

#[test]
fn domain_randomisation_varies_the_episode() {
    let mut env = env_for("levels/exp4.ron", &[]);
    let mut frictions = Vec::new();
    let mut clutters = Vec::new();
    for s in 0..20 {
        let info = env.reset(Some(s)).unwrap();
        assert!((0.1..=0.4).contains(&info.friction_coeff));
        assert!((1..=3).contains(&info.clutter_items));
        frictions.push(info.friction_coeff);
        clutters.push(info.clutter_items);
    }
    frictions.dedup();
    clutters.sort();
    clutters.dedup();
    assert!(frictions.len() > 10 && clutters.len() >= 2);
}
