//! The same level, seed and actions give the same episode, bit for bit.

use crate::env_for;
use bge::eval::action_rng;
use rand::Rng;
use sha2::{Digest, Sha256};

/// Hashes every body's pose and velocity bits, the reward and the observation after each of
/// `steps` seeded random steps (resetting with the next seed when an episode ends).
fn trace_hash(level: &str, sets: &[&str], seed: u64, steps: usize) -> String {
    let mut env = env_for(level, sets);
    let mut rng = action_rng(seed);
    let mut h = Sha256::new();
    let mut episode = 0;
    env.reset(Some(seed)).unwrap();
    for _ in 0..steps {
        if env.needs_reset() {
            episode += 1;
            env.reset(Some(seed + episode)).unwrap();
        }
        let r = env.step(rng.random_range(0..4)).unwrap();
        h.update(r.record.reward.to_bits().to_le_bytes());
        for b in env.body_states() {
            for x in b.pose.iter().chain(&b.velocity) {
                h.update(x.to_bits().to_le_bytes());
            }
        }
        h.update(env.observation());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

const UPDATE: &str = "If this change is meant to alter the simulation (physics, spawning, rewards or \
rendering), run `cargo test --release determinism -- --nocapture`, check the new behaviour, \
and paste the printed hash here. If it is not meant to, you have found a regression.";

#[test]
fn determinism_hash_over_800_seeded_steps() {
    for (level, expected) in [
        ("levels/exp3.ron", "e7c625b134b0da6ab44095d1033d826969d420ef71d3459c3c2ca4e61d1b553f"),
        ("levels/exp4.ron", "b10a00ea4ddc394e6872fead616908702f22cf6f5221b8664843565b1aedb285"),
    ] {
        let got = trace_hash(level, &[], 7, 800);
        println!("{level}: {got}");
        assert_eq!(got, expected, "{level}: the determinism hash changed.\n{UPDATE}");
    }
}

#[test]
fn an_episode_does_not_depend_on_the_ones_before() {
    let fresh = trace_hash("levels/exp3.ron", &[], 11, 60);
    // Run other episodes in the same env first, then the same seed again.
    let mut env = env_for("levels/exp3.ron", &[]);
    for s in 0..5 {
        env.reset(Some(100 + s)).unwrap();
        for _ in 0..30 {
            if env.needs_reset() {
                break;
            }
            env.step(0).unwrap();
        }
    }
    drop(env);
    let again = trace_hash("levels/exp3.ron", &[], 11, 60);
    assert_eq!(fresh, again);

    // And inside one env: replaying a seed after other episodes gives the same states.
    let mut env = env_for("levels/exp3.ron", &[]);
    let run = |env: &mut bge::env::Env| {
        env.reset(Some(5)).unwrap();
        let mut out = Vec::new();
        for a in [0, 0, 2, 0, 3, 1, 0, 0] {
            if env.needs_reset() {
                break;
            }
            env.step(a).unwrap();
            out.push(env.body_states());
        }
        out
    };
    let first = run(&mut env);
    env.reset(Some(77)).unwrap();
    // Two resets with no step between them (Gymnasium's checker does this).
    env.reset(Some(78)).unwrap();
    env.step(0).unwrap();
    let second = run(&mut env);
    assert_eq!(first, second);
}

#[test]
fn evaluation_is_the_same_for_any_jobs_and_batch() {
    use bge::eval::{EvalOptions, evaluate};
    use bge::policy::PolicySpec;
    let level = bge::level::Level::load(crate::repo("levels/exp3.ron")).unwrap();
    let run = |jobs, batch| {
        let opts = EvalOptions { episodes: 12, seed: 3, jobs, batch, curriculum_final: true, record_offset: 0, first: 0 };
        let (random, _) = PolicySpec::Random.resolve(&level.config, None).unwrap();
        evaluate(&level, &random, &opts, &|_| {}).unwrap()
    };
    let a = run(1, 1);
    assert_eq!(a, run(2, 1));
    assert_eq!(a, run(2, 5));
    assert_eq!(a, run(1, 12));
    assert_eq!(a.len(), 12);
    assert!(a.windows(2).all(|w| w[0].index + 1 == w[1].index));
}

#[test]
fn expert_evaluation_is_the_same_for_any_jobs_and_batch() {
    // The expert remembers the states of its episode (loop memory). That memory travels
    // with the environment: it used to belong to a batch position, so an environment that
    // moved up the batch as others finished lost it, and episodes 185, 198 and 199 below
    // ended differently with 2 jobs × batch 8 than with 1 × 1.
    use bge::eval::{EvalOptions, evaluate};
    use bge::policy::PolicySpec;
    let level = bge::level::Level::load(crate::repo("levels/exp6.ron")).unwrap();
    let run = |jobs, batch| {
        let opts = EvalOptions { episodes: 40, seed: 0, jobs, batch, curriculum_final: true, record_offset: 0, first: 160 };
        let (expert, _) = PolicySpec::Expert.resolve(&level.config, None).unwrap();
        evaluate(&level, &expert, &opts, &|_| {}).unwrap()
    };
    let a = run(1, 1);
    assert_eq!(a, run(2, 8));
    assert_eq!(a.len(), 40);
}

#[test]
fn an_env_given_a_new_level_plays_what_a_fresh_env_plays() {
    // Env::set_level keeps the app and gives it another level (the editor's preview): the
    // episodes it then plays are bit for bit those of Env::new on that level.
    // In place between levels without a curriculum and between curriculum levels; a new
    // app where the curriculum comes or goes.
    let levels = ["levels/exp3.ron", "levels/exp6.ron", "levels/exp6.ron", "levels/exp3.ron", "levels/exp2.ron", "levels/default.ron"];
    let mut reused = bge::env::Env::new(bge::level::Level::load(crate::repo(levels[0])).unwrap()).unwrap();
    reused.reset(Some(1)).unwrap();
    for _ in 0..5 {
        reused.step(0).unwrap();
    }
    for path in levels.iter().rev() {
        let level = bge::level::Level::load(crate::repo(path)).unwrap();
        reused.set_level(level.clone()).unwrap();
        let mut fresh = bge::env::Env::new(level).unwrap();
        for seed in [Some(7), None] {
            reused.reset(seed).unwrap();
            fresh.reset(seed).unwrap();
            assert_eq!(reused.observation(), fresh.observation(), "{path}: the first observation");
            for t in 0..60 {
                let (a, b) = (reused.step(t % 4).unwrap(), fresh.step(t % 4).unwrap());
                assert_eq!(a, b, "{path}: step {t}");
                assert_eq!(reused.observation(), fresh.observation(), "{path}: step {t}");
                if a.record.terminated || a.record.truncated {
                    break;
                }
            }
            assert_eq!(reused.body_states(), fresh.body_states(), "{path}");
        }
    }
    // A level that does not validate changes nothing.
    let mut bad = bge::level::Level::load(crate::repo("levels/exp3.ron")).unwrap();
    bad.config.agent_act_repeat = 0;
    assert!(reused.set_level(bad).is_err());
    assert_eq!(reused.level().name, "exp3");
}
