//! Exact state (`Env::save_state` / `Env::load_state`) and canonical episodes: a loaded state
//! continues bit for bit as the original, and an episode depends only on its level's config,
//! its seed and its actions.

use crate::{env_for, repo};
use bge::env::Env;
use bge::eval::action_rng;
use bge::sim::exact::SimState;
use rand::Rng;

/// One step's every output, as bits: the record, the info, each body's pose and velocity,
/// the observation.
#[derive(Debug, PartialEq)]
struct Trace {
    record: String,
    bodies: Vec<u32>,
    obs: Vec<u8>,
}

fn trace(env: &mut Env, r: &bge::env::StepResult) -> Trace {
    // `{:?}` of an f32 is its shortest round-trip text: distinct bits, distinct text (0.0 / -0.0 too).
    let record = format!("{:?} {:?}", r.record, r.info);
    let bodies = env.body_states().iter().flat_map(|b| b.pose.iter().chain(&b.velocity).map(|x| x.to_bits()).collect::<Vec<_>>()).collect();
    Trace { record, bodies, obs: env.observation().to_vec() }
}

/// Plays `actions` from the env's current state, one trace per step (stopping at the end).
fn play(env: &mut Env, actions: &[i64]) -> Vec<Trace> {
    let mut out = Vec::new();
    for &a in actions {
        if env.needs_reset() {
            break;
        }
        let r = env.step(a).unwrap();
        out.push(trace(env, &r));
    }
    out
}

/// Some other episodes in `env`, so that its world has a history.
fn other_episodes(env: &mut Env, seed: u64, n: u64) {
    let mut rng = action_rng(seed);
    for k in 0..n {
        env.reset(Some(seed * 1000 + k)).unwrap();
        for _ in 0..rng.random_range(1..40) {
            if env.needs_reset() {
                break;
            }
            env.step(rng.random_range(0..4)).unwrap();
        }
    }
}

fn shipped_levels() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(repo("levels"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ron"))
        .map(|p| format!("levels/{}", p.file_name().unwrap().to_string_lossy()))
        .collect();
    v.sort();
    v
}

/// At random points of random episodes of every shipped level, under both controls and with
/// domain randomisation: save, play M steps; load into a fresh env, into the same env after
/// other episodes, and from the state's bytes; the same actions give the same traces.
#[test]
fn a_loaded_state_continues_bit_for_bit() {
    let mut cases = 0;
    for level in shipped_levels() {
        for control in ["momentum", "direct"] {
            for domain in [false, true] {
                let sets = [format!("gripper_control={control}"), format!("randomise_domain={domain}")];
                let sets: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
                let ov: Vec<_> = sets.iter().map(|s| bge::config::parse_override(s).unwrap()).collect();
                // Domain randomisation is for randomised levels; a fixed layout refuses it.
                let Ok(mut env) = Env::from_path(repo(&level), &ov) else { continue };
                env.set_curriculum_mode(bge::env::CurriculumMode::Progress);
                for ep in 0..2u64 {
                    let seed = 17 + 31 * ep + cases;
                    let mut rng = action_rng(seed);
                    env.reset(Some(seed)).unwrap();
                    let warm = rng.random_range(0..60);
                    let warm_actions: Vec<i64> = (0..warm).map(|_| rng.random_range(0..4)).collect();
                    play(&mut env, &warm_actions);
                    if env.needs_reset() {
                        continue;
                    }
                    let state = env.save_state();
                    let actions: Vec<i64> = (0..40).map(|_| rng.random_range(0..4)).collect();
                    let want = play(&mut env, &actions);
                    assert!(!want.is_empty());
                    // The next episode after the end is the original's too (the random stream).
                    let next_want = env.reset(None).map(|i| format!("{i:?} {:?}", env.body_states())).unwrap();

                    let mut fresh = env_for(&level, &sets);
                    fresh.load_state(&state).unwrap();
                    assert_eq!(play(&mut fresh, &actions), want, "{level} {control} domain={domain}: fresh env");
                    assert_eq!(fresh.reset(None).map(|i| format!("{i:?} {:?}", fresh.body_states())).unwrap(), next_want);

                    other_episodes(&mut env, seed, 3);
                    env.load_state(&state).unwrap();
                    assert_eq!(play(&mut env, &actions), want, "{level} {control} domain={domain}: same env after other episodes");
                    // Twice in a row (the fast path: the same layout already spawned).
                    env.load_state(&state).unwrap();
                    assert_eq!(play(&mut env, &actions), want, "{level} {control} domain={domain}: loaded again");

                    let bytes = state.to_bytes().unwrap();
                    let read = SimState::from_bytes(&bytes).unwrap();
                    let mut from_file = env_for(&level, &sets);
                    from_file.load_state(&read).unwrap();
                    assert_eq!(play(&mut from_file, &actions), want, "{level} {control} domain={domain}: from bytes");
                    cases += 1;
                }
            }
        }
    }
    assert!(cases >= 20, "only {cases} cases ran");
}

#[test]
fn a_state_of_another_level_is_refused_by_name() {
    let mut a = env_for("levels/exp3.ron", &[]);
    a.reset(Some(1)).unwrap();
    let s = a.save_state();
    let mut b = env_for("levels/exp2.ron", &[]);
    let e = b.load_state(&s).unwrap_err().to_string();
    assert!(e.contains("exp3") && e.contains("exp2"), "{e}");
    let mut c = env_for("levels/exp3.ron", &["agent_speed=50"]);
    let e = c.load_state(&s).unwrap_err().to_string();
    assert!(e.contains("agent_speed"), "{e}");
    // The seed only starts the random stream, which the state carries.
    let mut d = env_for("levels/exp3.ron", &["seed=5"]);
    d.load_state(&s).unwrap();
    assert!(SimState::from_bytes(b"{\"version\": 99}").unwrap_err().to_string().contains("99"));
    assert!(SimState::from_bytes(b"not a state").is_err());
}

/// Every step of `n` seeded random-action episodes, as traces.
fn episodes(env: &mut Env, seeds: impl Iterator<Item = u64>) -> Vec<Vec<Trace>> {
    seeds
        .map(|s| {
            env.reset(Some(s)).unwrap();
            let mut rng = action_rng(s);
            let actions: Vec<i64> = (0..120).map(|_| rng.random_range(0..4)).collect();
            play(env, &actions)
        })
        .collect()
}

#[test]
fn a_curriculum_stage_is_the_plain_level_with_its_config() {
    // exp6's final stage is exp3's task: exp6's config without its curriculum.
    let mut staged = env_for("levels/exp6.ron", &[]);
    staged.set_curriculum_mode(bge::env::CurriculumMode::Final);
    let mut plain_level = bge::level::Level::load(repo("levels/exp6.ron")).unwrap();
    plain_level.curriculum = None;
    let mut plain = Env::new(plain_level).unwrap();
    for (k, (a, b)) in episodes(&mut staged, 0..60).iter().zip(episodes(&mut plain, 0..60)).enumerate() {
        // The info's `curriculum` differs by design; everything else must not.
        let strip = |t: &Trace| (t.record.split(" Info").next().unwrap().to_owned(), t.bodies.clone(), t.obs.clone());
        assert_eq!(a.len(), b.len(), "episode {k}: lengths");
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            let (x, y) = (strip(x), strip(y));
            assert!(x == y, "episode {k}, step {}: {} / {}\nbodies {:?}\n    vs {:?}", i + 1, x.0, y.0, x.1, y.1);
        }
    }
}

#[test]
fn an_episode_after_a_thousand_others_is_the_first() {
    let mut env = env_for("levels/exp3.ron", &[]);
    let first = episodes(&mut env, [42].into_iter());
    for k in 0..1000u64 {
        env.reset(Some(10_000 + k)).unwrap();
        for a in 0..(k % 5) as i64 {
            if env.needs_reset() {
                break;
            }
            env.step(a % 4).unwrap();
        }
    }
    assert_eq!(episodes(&mut env, [42].into_iter()), first);
}

/// Save + load with 10 clutter items costs about one step (the aim: under 20 µs together).
/// Medians of many, so a busy machine does not decide; printed for the benchmark notes.
#[test]
fn save_and_load_cost_about_a_step() {
    use std::time::Instant;
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut env = env_for("levels/exp3.ron", &["clutter_items=10"]);
    let mut other = env_for("levels/exp3.ron", &["clutter_items=10"]);
    env.set_pixels(false);
    other.set_pixels(false);
    env.reset(Some(3)).unwrap();
    for a in [0, 0, 2, 0, 0, 3, 0, 0] {
        env.step(a).unwrap();
    }
    let mut rng = action_rng(3);
    let (mut save, mut load, mut step) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..300 {
        let t = Instant::now();
        let s = env.save_state();
        save.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        other.load_state(&s).unwrap();
        load.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let r = other.step(rng.random_range(0..4)).unwrap();
        step.push(t.elapsed().as_secs_f64() * 1e6);
        assert!(!r.record.done() || other.needs_reset());
    }
    // Loading a state of another episode spawns its entities anew (the slow path).
    let mut third = env_for("levels/exp3.ron", &["clutter_items=10"]);
    third.reset(Some(4)).unwrap();
    let (a, b) = (env.save_state(), third.save_state());
    let mut respawn = Vec::new();
    for k in 0..100 {
        let t = Instant::now();
        other.load_state(if k % 2 == 0 { &a } else { &b }).unwrap();
        respawn.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let (save, load, step, respawn) = (median(save), median(load), median(step), median(respawn));
    println!(
        "10 clutter, state only: save {save:.1} µs, load {load:.1} µs, save + load {:.1} µs; a step {step:.1} µs; a load that respawns another episode {respawn:.1} µs",
        save + load
    );
    assert!(save + load < 4.0 * step, "save {save:.1} µs + load {load:.1} µs against a step of {step:.1} µs");
}
