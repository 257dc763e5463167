//! `bge soak --steps N`: random play across the shipped levels, both control modes, with
//! and without domain randomisation, checking every step's invariants: no panic, every
//! reward and body state finite, and no body centre outside the world while the episode
//! goes on (SPEC §1: leaving the world ends it). A development tool, like `bge fuzz`.

use crate::env::Env;
use anyhow::bail;
use clap::Args;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Agent steps in all (split evenly over the configurations).
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u64).range(1..=100_000_000_000))]
    pub steps: u64,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::limits::count(crate::limits::MAX_JOBS))]
    pub jobs: Option<usize>,
    /// The seed of the actions and episodes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The levels (default: levels/exp1.ron … exp6.ron).
    #[arg(long, num_args = 1..)]
    pub levels: Vec<PathBuf>,
}

/// What one configuration's run saw.
#[derive(Debug, Default)]
struct Tally {
    steps: u64,
    episodes: u64,
    failures: u64,
}

fn soak_one(level: &crate::level::Level, steps: u64, seed: u64) -> anyhow::Result<Tally> {
    let mut env = Env::new(level.clone())?;
    env.set_pixels(false);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Tally::default();
    env.reset(Some(rng.random()))?;
    let size = crate::WORLD_SIZE;
    while t.steps < steps {
        let a = rng.random_range(0..4);
        let r = env.step(a)?;
        t.steps += 1;
        if !r.record.reward.is_finite() {
            bail!("{}: step {} of episode {}: reward {}", level.name, r.info.steps, t.episodes, r.record.reward);
        }
        for b in env.body_states() {
            if b.pose.iter().chain(&b.velocity).any(|v| !v.is_finite()) {
                bail!("{}: step {} of episode {}: body `{}` is not finite: {:?} {:?}", level.name, r.info.steps, t.episodes, b.name, b.pose, b.velocity);
            }
            let inside = (0.0..=size).contains(&b.pose[0]) && (0.0..=size).contains(&b.pose[1]);
            if !inside && !r.record.terminated {
                bail!(
                    "{}: step {} of episode {}: body `{}` at {:?} is outside the world and the episode goes on",
                    level.name,
                    r.info.steps,
                    t.episodes,
                    b.name,
                    b.pose
                );
            }
        }
        if r.record.done() {
            t.episodes += 1;
            t.failures += env.episode().outcome.is_some_and(|o| o == crate::sim::Outcome::Failure) as u64;
            env.reset(Some(rng.random()))?;
        }
    }
    Ok(t)
}

pub fn run(a: SoakArgs) -> anyhow::Result<ExitCode> {
    let levels: Vec<PathBuf> = if a.levels.is_empty() { (1..=6).map(|i| PathBuf::from(format!("levels/exp{i}.ron"))).collect() } else { a.levels.clone() };
    let mut configs = Vec::new();
    for path in &levels {
        let base = crate::level::Level::load(path)?;
        for control in ["momentum", "direct"] {
            for domain in [false, true] {
                let mut l = base.clone();
                let mut sets = vec![format!("gripper_control={control}")];
                if domain {
                    // Domain randomisation needs random layouts (a fixed layout excludes it).
                    l.layout = None;
                    sets.extend(["randomise=true".to_string(), "randomise_domain=true".to_string()]);
                }
                let l = l.with_sets(path, &sets)?;
                configs.push((format!("{} {control}{}", base.name, if domain { " +domain" } else { "" }), l));
            }
        }
    }
    let per = a.steps.div_ceil(configs.len() as u64);
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).min(configs.len());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some((name, level)) = configs.get(i) else { break };
                    let r = soak_one(level, per, crate::util::episode_seed(a.seed, i as u64));
                    results.lock().unwrap_or_else(|p| p.into_inner()).push((i, name.clone(), r));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    results.sort_by_key(|r| r.0);
    let (mut steps, mut episodes, mut bad) = (0u64, 0u64, 0usize);
    for (_, name, r) in &results {
        match r {
            Ok(t) => {
                println!("  {name:<28} {:>10} steps {:>8} episodes {:>7} failures", t.steps, t.episodes, t.failures);
                steps += t.steps;
                episodes += t.episodes;
            }
            Err(e) => {
                bad += 1;
                println!("  {name:<28} FAILED: {e:#}");
            }
        }
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "soak: {steps} random steps, {episodes} episodes, {} configurations, {jobs} threads, {secs:.1} s ({:.0} steps/s): {}",
        configs.len(),
        steps as f64 / secs.max(1e-9),
        if bad == 0 { "every invariant held".to_string() } else { format!("{bad} configurations FAILED") }
    );
    Ok(if bad == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
