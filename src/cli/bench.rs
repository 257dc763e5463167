//! `bge bench LEVEL`: environment steps per second (random actions, image observations,
//! resets included) on one thread and on all cores; with `--policy`, policy-driven
//! evaluation steps/s next to bare inference on the same batch size.

use crate::alloc_count::{self, Counts};
use crate::env::Env;
use crate::eval::action_rng;
use crate::policy::{OnnxPolicy, Selection};
use clap::Args;
use rand::Rng;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The level file.
    pub level: PathBuf,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Also measure this ONNX policy.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Batch sizes for the policy measurement.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1usize, 8, 32], value_parser = crate::limits::count(crate::limits::MAX_BATCH))]
    pub batch: Vec<usize>,
    /// Threads for the all-cores figure (default: all cores).
    #[arg(long, value_parser = crate::limits::count(crate::limits::MAX_JOBS))]
    pub jobs: Option<usize>,
    /// Also time the vector env (the Python binding's engine): this many envs stepped
    /// together on 1 and on all threads.
    #[arg(long, value_name = "N", value_parser = crate::limits::count(crate::limits::MAX_VECTOR_ENVS))]
    pub vector: Option<usize>,
    /// Also time seeking in this MCAP recording: random steps looked up through its chunk
    /// index (what the replay tool's timeline does).
    #[arg(long, value_name = "FILE.mcap")]
    pub seek: Option<PathBuf>,
    /// Also time the state-only env (no raster, random actions) and the privileged
    /// expert's decisions (on the states of expert-driven episodes).
    #[arg(long)]
    pub expert: bool,
    /// With `--expert`: the steps its rollouts look ahead (0: its reactive controller
    /// alone; default 32, the expert every policy is compared with).
    #[arg(long, value_name = "H", requires = "expert", value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=crate::limits::MAX_EXPERT_HORIZON))]
    pub expert_horizon: Option<usize>,
    /// Also count heap allocations per environment step after a warm-up, and per reset,
    /// with and without pixels (the `bge` binary's counting allocator).
    #[arg(long)]
    pub allocs: bool,
    /// Also time the raster alone: the level's observation frame (its view and channels)
    /// drawn from the scenes of random-action episodes, by this thread's CPU time; and the
    /// 800 × 800 full frame.
    #[arg(long)]
    pub raster: bool,
    /// Config overrides, `key=value`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// This thread's CPU time, from Linux's scheduler statistics (`/proc/thread-self/schedstat`,
/// nanoseconds on the CPU); elsewhere, or if it cannot be read, the wall clock.
fn thread_cpu_time() -> Duration {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let on_cpu = std::fs::read_to_string("/proc/thread-self/schedstat").ok().and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok());
    on_cpu.map(Duration::from_nanos).unwrap_or_else(|| START.get_or_init(Instant::now).elapsed())
}

/// The scenes of random-action episodes of a level (after every step), `n` of them.
fn scenes(level: &crate::level::Level, n: usize) -> anyhow::Result<Vec<crate::observe::Scene>> {
    let mut env = Env::new(level.clone())?;
    env.set_pixels(false);
    let mut rng = action_rng(5);
    let mut out = Vec::with_capacity(n);
    let mut episode = 0;
    env.reset(Some(5))?;
    while out.len() < n {
        if env.needs_reset() {
            episode += 1;
            env.reset(Some(5 + episode))?;
        }
        env.step(rng.random_range(0..4))?;
        out.extend(env.scene());
    }
    Ok(out)
}

/// Mean CPU time per frame drawing every scene `rounds` times with `draw`.
fn per_frame(scenes: &[crate::observe::Scene], rounds: usize, mut draw: impl FnMut(&crate::observe::Scene)) -> Duration {
    let t = thread_cpu_time();
    for _ in 0..rounds {
        for s in scenes {
            draw(s);
        }
    }
    (thread_cpu_time() - t) / (rounds * scenes.len()).max(1) as u32
}

/// What [`alloc_counts`] measured over the counted steps and the resets among them.
struct StepCosts {
    steps: u64,
    step_counts: Counts,
    step_time: Duration,
    resets: u64,
    reset_counts: Counts,
    reset_time: Duration,
}

/// Allocations and time per step and per reset of random-action episodes, counted after
/// `warmup` steps.
fn alloc_counts(level: &crate::level::Level, pixels: bool, warmup: u64, steps: u64) -> anyhow::Result<StepCosts> {
    let mut env = Env::new(level.clone())?;
    env.set_pixels(pixels);
    let mut rng = action_rng(7);
    let mut episode = 0u64;
    let mut state = if pixels { Vec::new() } else { vec![0f32; env.state_len()] };
    env.reset(Some(0))?;
    let mut c =
        StepCosts { steps, step_counts: Counts::default(), step_time: Duration::ZERO, resets: 0, reset_counts: Counts::default(), reset_time: Duration::ZERO };
    for k in 0..warmup + steps {
        let counted = k >= warmup;
        if env.needs_reset() {
            episode += 1;
            let t = Instant::now();
            alloc_count::start();
            env.reset(Some(episode))?;
            let n = alloc_count::stop();
            if counted {
                c.reset_time += t.elapsed();
                c.reset_counts += n;
                c.resets += 1;
            }
        }
        let a = rng.random_range(0..4);
        let t = Instant::now();
        alloc_count::start();
        env.step(a)?;
        if !pixels {
            // The state-only step's observation is its state vector.
            env.write_state(&mut state);
        }
        let n = alloc_count::stop();
        if counted {
            c.step_time += t.elapsed();
            c.step_counts += n;
        }
    }
    Ok(c)
}

/// Drives state-only episodes with the expert for `secs`; returns (decisions, time spent
/// deciding, episodes, successes).
fn expert_decisions(level: &crate::level::Level, secs: f64, horizon: usize) -> anyhow::Result<(u64, Duration, u64, u64)> {
    let mut env = Env::new(level.clone())?;
    env.set_pixels(false);
    env.set_curriculum_mode(crate::env::CurriculumMode::Final);
    let (mut n, mut spent, mut episodes, mut wins) = (0u64, Duration::ZERO, 0u64, 0u64);
    let mut expert = crate::policy::Expert::new();
    expert.horizon = horizon;
    env.reset(Some(crate::util::episode_seed(0, 0)))?;
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < deadline {
        let t = Instant::now();
        let a = expert.action(&env);
        spent += t.elapsed();
        n += 1;
        let r = env.step(a.index() as i64)?;
        if r.record.done() {
            episodes += 1;
            wins += r.info.is_success as u64;
            env.reset(Some(crate::util::episode_seed(0, episodes)))?;
        }
    }
    Ok((n, spent, episodes, wins))
}

/// Steps an env with random actions for `secs`; returns steps taken. With `pixels` off it
/// is the state-only env: no raster, the state vector written after every step instead.
fn random_steps(level: &crate::level::Level, secs: f64, seed: u64, pixels: bool) -> anyhow::Result<u64> {
    let mut env = Env::new(level.clone())?;
    env.set_pixels(pixels);
    let mut state = if pixels { Vec::new() } else { vec![0f32; env.state_len()] };
    let mut rng = action_rng(seed);
    let mut episode = 0u64;
    env.reset(Some(seed))?;
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    let mut steps = 0u64;
    while Instant::now() < deadline {
        for _ in 0..64 {
            if env.needs_reset() {
                episode += 1;
                env.reset(Some(seed.wrapping_add(episode)))?;
            }
            env.step(rng.random_range(0..4))?;
            if !pixels {
                env.write_state(&mut state);
            }
            steps += 1;
        }
    }
    Ok(steps)
}

pub fn run(a: BenchArgs) -> anyhow::Result<ExitCode> {
    let level = super::load_level(&a.level, &a.set)?;
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 3600.0) {
        anyhow::bail!("--seconds must be a number in (0, 3600], found {}", a.seconds);
    }
    let jobs = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    println!("{}: random actions, {}-channel observations, resets included", crate::util::printable(&level.name), level.config.obs_channels());
    let one = random_steps(&level, a.seconds, 1, true)?;
    println!("  1 thread : {:>9.0} steps/s ({:.1} µs/step)", one as f64 / a.seconds, a.seconds * 1e6 / one as f64);
    let total: anyhow::Result<u64> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..jobs)
            .map(|j| {
                let level = &level;
                s.spawn(move || random_steps(level, a.seconds, 100 + j as u64, true))
            })
            .collect();
        hs.into_iter().map(|h| h.join().map_err(|_| anyhow::anyhow!("a bench thread panicked"))?).sum()
    });
    let total = total?;
    println!("  {jobs} threads: {:>9.0} steps/s", total as f64 / a.seconds);

    if a.allocs {
        if !alloc_count::installed() {
            anyhow::bail!("--allocs needs the bge binary's counting allocator, which this program does not have");
        }
        for pixels in [true, false] {
            let c = alloc_counts(&level, pixels, 2_000, 20_000)?;
            let per = |x: u64, k: u64| x as f64 / k.max(1) as f64;
            let us = |d: Duration, k: u64| d.as_secs_f64() * 1e6 / k.max(1) as f64;
            println!(
                "  {} after 2,000 warm-up steps, over {} steps and {} resets: per step {:.2} allocations ({:.0} bytes), {:.1} µs; per reset {:.1} allocations ({:.0} bytes), {:.1} µs",
                if pixels { "pixels:    " } else { "state only:" },
                c.steps,
                c.resets,
                per(c.step_counts.allocs, c.steps),
                per(c.step_counts.bytes, c.steps),
                us(c.step_time, c.steps),
                per(c.reset_counts.allocs, c.resets),
                per(c.reset_counts.bytes, c.resets),
                us(c.reset_time, c.resets)
            );
        }
    }
    if a.raster {
        let c = &level.config;
        let scenes = scenes(&level, 4096)?;
        let mut out = vec![0u8; crate::observe::OBS_SIZE * crate::observe::OBS_SIZE * if c.grayscale { 1 } else { 3 }];
        // Warm-up, then the measurement.
        per_frame(&scenes, 1, |s| crate::observe::observe(s, c.transpose, c.grayscale, &mut out));
        let obs = per_frame(&scenes, 50, |s| crate::observe::observe(s, c.transpose, c.grayscale, &mut out));
        let full = per_frame(&scenes[..256], 2, |s| drop(std::hint::black_box(crate::observe::full_frame(s))));
        println!(
            "  raster (CPU time, {} scenes of random episodes): 84 × 84 {} {} frame {:.2} µs; 800 × 800 RGB full frame {:.1} µs",
            scenes.len(),
            if c.transpose { "agent-centric" } else { "fixed" },
            if c.grayscale { "gray" } else { "RGB" },
            obs.as_secs_f64() * 1e6,
            full.as_secs_f64() * 1e6
        );
    }
    if a.expert {
        let one = random_steps(&level, a.seconds, 1, false)?;
        println!("  state only (no raster), 1 thread: {:>9.0} steps/s ({:.1} µs/step)", one as f64 / a.seconds, a.seconds * 1e6 / one as f64);
        let horizon = a.expert_horizon.unwrap_or(crate::policy::expert::HORIZON);
        let (n, spent, episodes, wins) = expert_decisions(&level, a.seconds, horizon)?;
        println!(
            "  expert (horizon {horizon}): {:>9.0} decisions/s ({:.2} µs each) over {episodes} state-only episodes ({wins} successes)",
            n as f64 / spent.as_secs_f64().max(1e-9),
            spent.as_secs_f64() * 1e6 / n.max(1) as f64
        );
    }
    if let Some(n) = a.vector {
        if let Some(w) = crate::limits::check_env_memory(n as u64).map_err(anyhow::Error::msg)? {
            eprintln!("warning: {w}");
        }
        for threads in [1, jobs] {
            let rss0 = resident_bytes();
            let mut v = crate::vector::VectorEnv::new(&level, n, threads, crate::vector::Autoreset::SameStep, crate::env::CurriculumMode::Progress)?;
            let len = v.obs_len() * n;
            let (mut obs, mut fin) = (vec![0u8; len], vec![0u8; len]);
            let (mut r, mut te, mut tr) = (vec![0f32; n], vec![false; n], vec![false; n]);
            v.reset(&(0..n as u64).map(Some).collect::<Vec<_>>(), &mut obs)?;
            if let (Some(a0), Some(a1), 1) = (rss0, resident_bytes(), threads) {
                // What the binding's limits::ENV_BYTES estimates, measured: the resident
                // memory the envs and their buffers added, after their first reset.
                println!(
                    "  vector of {n}: {:.2} MB resident per environment after reset (limits::ENV_BYTES estimates {:.2})",
                    a1.saturating_sub(a0) as f64 / n as f64 / 1e6,
                    crate::limits::ENV_BYTES as f64 / 1e6
                );
            }
            let mut rng = action_rng(3);
            let mut acts = vec![0i64; n];
            let deadline = Instant::now() + Duration::from_secs_f64(a.seconds);
            let mut steps = 0u64;
            let t = Instant::now();
            while Instant::now() < deadline {
                for x in acts.iter_mut() {
                    *x = rng.random_range(0..4);
                }
                let out = crate::vector::StepOut { obs: &mut obs, rewards: &mut r, terminated: &mut te, truncated: &mut tr, final_obs: Some(&mut fin) };
                v.step(&acts, out)?;
                steps += n as u64;
            }
            println!("  vector of {n}, {threads} thread(s): {:>9.0} steps/s", steps as f64 / t.elapsed().as_secs_f64());
        }
    }
    if let Some(file) = &a.seek {
        let t = Instant::now();
        let bytes = crate::util::read_bounded(file, crate::limits::MAX_DATA_BYTES).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
        let chunks = crate::record::read::chunk_times(&bytes).ok_or_else(|| anyhow::anyhow!("{}: no summary (truncated?)", file.display()))?;
        let open = t.elapsed();
        let (t0, t1) = (chunks.first().map(|c| c.0).unwrap_or(0), chunks.last().map(|c| c.1).unwrap_or(0));
        let mut rng = action_rng(7);
        let mut worst = Duration::ZERO;
        let mut total = Duration::ZERO;
        let n = 50;
        let mut found = 0;
        for _ in 0..n {
            // A frame time: the recorded log times are multiples of 20 ms.
            let want = rng.random_range(t0..=t1) / 20_000_000 * 20_000_000;
            let s = Instant::now();
            let msgs = crate::record::read::messages_at(&bytes, want).unwrap_or_default();
            let d = s.elapsed();
            found += (!msgs.is_empty()) as usize;
            worst = worst.max(d);
            total += d;
        }
        println!(
            "{}: {} bytes, {} chunks; read + summary {:.1} ms; {n} random seeks: mean {:.2} ms, max {:.2} ms ({found} landed on a step)",
            file.display(),
            bytes.len(),
            chunks.len(),
            open.as_secs_f64() * 1e3,
            total.as_secs_f64() * 1e3 / n as f64,
            worst.as_secs_f64() * 1e3
        );
    }
    if let Some(model) = &a.policy {
        let backend = crate::policy::onnx::backend()?.name.clone();
        println!("{}: backend {backend}", model.display());
        for &b in &a.batch {
            let b = b.max(1);
            // Bare inference on real observations of this level, batch b, one thread per core.
            let mut env = Env::new(level.clone())?;
            env.reset(Some(0))?;
            let obs = env.observation().to_vec();
            let infer: anyhow::Result<u64> = std::thread::scope(|s| {
                let hs: Vec<_> = (0..jobs)
                    .map(|_| {
                        let obs = &obs;
                        s.spawn(move || -> anyhow::Result<u64> {
                            let mut p = OnnxPolicy::load(model, Selection::Greedy)?;
                            let batch: Vec<&[u8]> = (0..b).map(|_| obs.as_slice()).collect();
                            let deadline = Instant::now() + Duration::from_secs_f64(a.seconds);
                            let mut n = 0u64;
                            while Instant::now() < deadline {
                                p.infer(&batch)?;
                                n += b as u64;
                            }
                            Ok(n)
                        })
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().map_err(|_| anyhow::anyhow!("a bench thread panicked"))?).sum()
            });
            let infer = infer? as f64 / a.seconds;
            // Policy-driven evaluation through the real evaluator (`bge eval`'s code path):
            // `jobs` workers, each stepping b envs in lockstep with one policy call per step.
            // Grow the episode count until a run takes at least the measurement time.
            let spec = crate::policy::PolicySpec::Onnx { path: model.clone(), selection: Selection::Greedy };
            // Measure on any level, whatever the model's bge.level (its config is checked).
            let (loaded, _) = spec.resolve(&level.config, None)?;
            let mut episodes = jobs * b;
            let stepped: anyhow::Result<f64> = loop {
                let opts = crate::eval::EvalOptions { episodes, seed: 11, jobs, batch: b, curriculum_final: true, record_offset: 0, first: 0 };
                let t = Instant::now();
                let results = crate::eval::evaluate(&level, &loaded, &opts, &|_| {})?;
                let secs = t.elapsed().as_secs_f64();
                let steps: u64 = results.iter().map(|r| r.length as u64).sum();
                if secs >= a.seconds || episodes > 1_000_000 {
                    break Ok(steps as f64 / secs);
                }
                episodes = (episodes as f64 * (a.seconds / secs.max(1e-3)) * 1.2).ceil() as usize + 1;
            };
            let stepped = stepped?;
            println!(
                "  batch {b:>3}: evaluation {stepped:>8.0} steps/s | bare inference {infer:>8.0} obs/s | evaluation at {:.0}% of inference",
                100.0 * stepped / infer
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// This process's resident memory (`VmRSS` of /proc/self/status), bytes.
fn resident_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 = text.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}
