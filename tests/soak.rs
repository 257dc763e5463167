//! Memory over many resets. Its own test binary, so that the resident set it measures is
//! this test's alone (the integration tests in `tests/it` run in parallel threads of one
//! process).

/// The resident set of this process, KiB (Linux `/proc/self/status`).
fn rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).expect("VmRSS line");
    line.split_whitespace().nth(1).and_then(|v| v.parse().ok()).expect("VmRSS value")
}

#[test]
fn memory_stays_flat_over_100k_resets() {
    // One-step episodes without no-ops: almost all of the work is the reset (despawn the
    // old episode, spawn the new one). A leak of the size once found here (3.6 KB per
    // reset, removed-component records never cleared) grows 90,000 resets by 320 MB.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("levels/exp3.ron");
    let ov: Vec<_> = ["max_timesteps=1", "noops=0"].iter().map(|s| bge::config::parse_override(s).unwrap()).collect();
    let mut env = bge::env::Env::from_path(&path, &ov).unwrap();
    let mut episodes = |n: u64, from: u64| {
        for i in from..from + n {
            env.reset(Some(i)).unwrap();
            let r = env.step((i % 4) as i64).unwrap();
            assert!(r.record.terminated || r.record.truncated);
        }
    };
    episodes(10_000, 0);
    let after_10k = rss_kib();
    episodes(90_000, 10_000);
    let after_100k = rss_kib();
    let growth = after_100k.saturating_sub(after_10k);
    assert!(growth < 16 * 1024, "resident set grew {growth} KiB from 10,000 to 100,000 resets ({after_10k} -> {after_100k} KiB)");
}
