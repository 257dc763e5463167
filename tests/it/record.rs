//! MCAP recording: round trip, `bge verify` (identical, and a doctored file), a truncated
//! file, `bge render`.

use crate::{env_for, repo};
use bge::eval::action_rng;
use bge::record::read::Recording;
use bge::record::{EpisodeRecorder, RecordedEpisode, Recorder};
use rand::Rng;
use std::process::Command;

fn record_episodes(level: &str, n: u64, max_steps: usize) -> Vec<RecordedEpisode> {
    let mut env = env_for(level, &[]);
    let mut rec = EpisodeRecorder::new(&env, "random", None);
    let mut out = Vec::new();
    for e in 0..n {
        env.reset(Some(40 + e)).unwrap();
        rec.after_reset(&mut env, Some(40 + e));
        let mut rng = action_rng(40 + e);
        for _ in 0..max_steps {
            if env.needs_reset() {
                break;
            }
            let r = env.step(rng.random_range(0..4)).unwrap();
            rec.after_step(&mut env, &r.record);
        }
        out.push(rec.take_finished().or_else(|| rec.take_partial()).unwrap());
    }
    out
}

fn write(path: &std::path::Path, eps: &[RecordedEpisode]) {
    let mut r = Recorder::create(path).unwrap();
    for (i, e) in eps.iter().enumerate() {
        r.submit(i as u64, e.clone()).unwrap();
    }
    r.finish().unwrap();
}

#[test]
fn round_trip_keeps_every_state_and_step() {
    let dir = crate::scratch("record-rt");
    let path = dir.join("rt.mcap");
    let eps = record_episodes("levels/exp3.ron", 3, 400);
    // Submitted out of order, written in order.
    let mut r = Recorder::create(&path).unwrap();
    r.submit(1, eps[1].clone()).unwrap();
    r.submit(2, eps[2].clone()).unwrap();
    assert_eq!(r.episodes(), 0);
    r.submit(0, eps[0].clone()).unwrap();
    assert_eq!(r.episodes(), 3);
    r.finish().unwrap();
    let rec = Recording::open(&path).unwrap();
    assert!(!rec.truncated);
    assert_eq!(rec.episodes.len(), 3);
    for (k, (want, got)) in eps.iter().zip(&rec.episodes).enumerate() {
        assert_eq!(got.header.episode, k as u64);
        assert_eq!(got.header.seed, want.header.seed);
        assert_eq!(got.header.outcome, want.header.outcome);
        assert_eq!(got.steps.len(), want.steps.len());
        for ((a, b), st) in want.steps.iter().zip(&got.steps).zip(&got.states) {
            assert_eq!(a.state.bodies, st.bodies, "states survive bit for bit");
            let mut s = a.step.clone();
            s.episode = k as u64;
            assert_eq!(s, *b);
        }
        assert_eq!(got.frames.len(), want.steps.len());
        assert_eq!(got.frames[3], want.steps[3].frame);
    }
    assert_eq!(rec.attachments.len(), 1, "the level is attached once");
    let level_text = rec.attachments.values().next().unwrap();
    assert!(bge::level::Level::parse(level_text, std::path::Path::new("a.ron")).is_ok());
    // Log times are simulated time: 20 ms per physics frame, episodes one after another.
    let bytes = std::fs::read(&path).unwrap();
    let h1 = &rec.episodes[1].header;
    let last0 = rec.episodes[0].steps.last().unwrap().record.frames * 20_000_000;
    assert!(h1.start_time_ns > last0);
    let at = bge::record::read::messages_at(&bytes, h1.start_time_ns + 20_000_000 * rec.episodes[1].steps[2].record.frames).unwrap();
    assert!(at.iter().any(|(t, _)| t == "/bge/state"), "seeking through the chunk index finds the step");
}

#[test]
fn indexed_reading_gives_the_same_episodes_as_a_full_pass() {
    let dir = crate::scratch("record-indexed");
    let path = dir.join("ix.mcap");
    let eps = record_episodes("levels/exp3.ron", 5, 120);
    write(&path, &eps);
    let full = Recording::open(&path).unwrap();
    let ix = bge::record::read::IndexedRecording::open(&path).unwrap();
    assert!(!ix.truncated);
    assert_eq!(ix.episodes.len(), 5);
    assert_eq!(ix.attachments, full.attachments);
    for k in [4, 0, 2, 1, 3] {
        assert_eq!(ix.load(k).unwrap(), full.episodes[k], "episode {k} through the chunk index");
    }
    assert!(ix.load(5).unwrap_err().to_string().contains("no episode 5"));
    // A file cut short has no summary: it is read whole, every complete chunk of it.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let ix = bge::record::read::IndexedRecording::open(&cut).unwrap();
    assert!(ix.truncated && !ix.episodes.is_empty());
    assert_eq!(ix.load(0).unwrap(), full.episodes[0]);
}

fn bge(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bge")).args(args).current_dir(repo("")).output().unwrap()
}

#[test]
fn any_level_records_the_level_it_ran() {
    // A model made for exp2, evaluated on exp1 with --any-level: the recording names exp1
    // (the model check is skipped, the level is not renamed) and verifies.
    let dir = crate::scratch("record-any-level");
    let path = dir.join("any.mcap");
    let p = path.to_str().unwrap();
    let o = bge(&[
        "eval",
        "levels/exp1.ron",
        "--policy",
        "models/exp2_distilled.onnx",
        "--any-level",
        "--episodes",
        "2",
        "--jobs",
        "1",
        "--no-baseline",
        "--record",
        p,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = bge::record::read::Recording::open(&path).unwrap();
    assert_eq!(rec.episodes.len(), 2);
    for ep in &rec.episodes {
        assert_eq!(ep.header.level, "exp1");
        assert!(ep.header.level_attachment.starts_with("level/exp1-"), "{}", ep.header.level_attachment);
    }
    let o = bge(&["verify", p]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    // Without --any-level the same model is refused, naming both levels.
    let o = bge(&["eval", "levels/exp1.ron", "--policy", "models/exp2_distilled.onnx", "--episodes", "1", "--no-baseline"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("exp2") && err.contains("exp1"), "{err}");
}

#[test]
fn verify_passes_on_a_fresh_recording_and_catches_a_doctored_one() {
    let dir = crate::scratch("record-verify");
    let path = dir.join("eval.mcap");
    let p = path.to_str().unwrap();
    let o = bge(&["eval", "levels/exp6.ron", "--episodes", "4", "--jobs", "2", "--record", p, "--no-baseline", "--curriculum-start"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = bge(&["verify", p]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && out.contains("identical: 4 episodes"), "{out}");

    let mut eps = record_episodes("levels/exp3.ron", 2, 300);
    eps[1].steps[5].state.bodies[1].pose[0] += 0.001;
    let doctored = dir.join("doctored.mcap");
    write(&doctored, &eps);
    let o = bge(&["verify", doctored.to_str().unwrap()]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("episode 1: step 5: body `goal` differs"), "{out}");
}

#[test]
fn verify_fails_on_what_it_cannot_check_and_on_damage() {
    let dir = crate::scratch("record-verify-strict");
    let run = |name: &str, eps: &[RecordedEpisode]| {
        let path = dir.join(name);
        write(&path, eps);
        let o = bge(&["verify", path.to_str().unwrap()]);
        (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr))
    };
    let full = record_episodes("levels/exp3.ron", 3, 300);
    // An episode without steps (no /bge/step, no /bge/state) is not "identical".
    let mut eps = full.clone();
    eps[1].steps.clear();
    let (code, out) = run("no-steps.mcap", &eps);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("episode 1: no /bge/step"), "{out}");
    // An episode that stops before its end, in a file that does not.
    let mut eps = full.clone();
    eps[2].steps.truncate(20);
    let (code, out) = run("short.mcap", &eps);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("episode 2: the recording stops after step 19"), "{out}");
    // The last episode stopped by its recorder (no outcome: `bge play` quit mid-episode)
    // is re-simulated as far as it goes; an earlier one so marked is not accepted.
    let mut eps = full.clone();
    eps[2].steps.truncate(20);
    // What a recorder that stopped writes: the header's counts are the steps it has.
    eps[2].header.outcome = None;
    eps[2].header.left_world = None;
    eps[2].header.steps = 19;
    eps[2].header.episode_return = eps[2].steps[19].step.record.episode_return;
    let (code, out) = run("stopped.mcap", &eps);
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("identical: 2 episodes") && out.contains("episode 2 was stopped by its recorder after step 19"), "{out}");
    let mut eps = full.clone();
    eps[1].steps.truncate(20);
    eps[1].header.outcome = None;
    let (code, out) = run("stopped-early.mcap", &eps);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("episode 1: the recording stops after step 19"), "{out}");
    // A step missing from the middle.
    let mut eps = full.clone();
    eps[0].steps.remove(7);
    let (code, out) = run("gap.mcap", &eps);
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("episode 0: message 7 is numbered step 8"), "{out}");
    // One byte flipped in the data section is damage (inside a chunk: the chunk's CRC;
    // between chunks, in a message index: the data section's CRC), not an early end.
    let path = dir.join("whole.mcap");
    write(&path, &full);
    let whole = std::fs::read(&path).unwrap();
    for at in [whole.len() * 3 / 10, whole.len() / 2, whole.len() * 7 / 10] {
        let mut bytes = whole.clone();
        bytes[at] ^= 0x55;
        let flipped = dir.join("flipped.mcap");
        std::fs::write(&flipped, &bytes).unwrap();
        let o = bge(&["verify", flipped.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && !String::from_utf8_lossy(&o.stdout).contains("identical"), "byte {at}: {err}");
        assert!(err.contains("flipped.mcap") && err.contains("corrupt"), "byte {at}: {err}");
    }
}

#[test]
fn a_truncated_recording_still_reads_its_complete_chunks() {
    let dir = crate::scratch("record-trunc");
    let path = dir.join("long.mcap");
    let eps = record_episodes("levels/exp3.ron", 25, 300);
    write(&path, &eps);
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let rec = Recording::open(&cut).unwrap();
    assert!(rec.truncated);
    assert!(!rec.episodes.is_empty() && rec.episodes.len() < 25, "{}", rec.episodes.len());
    let full = Recording::open(&path).unwrap();
    assert_eq!(rec.episodes[0], full.episodes[0]);
    let o = bge(&["verify", cut.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(String::from_utf8_lossy(&o.stderr).contains("the file ends early"));
    // Not a recording at all.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not mcap").unwrap();
    let e = Recording::open(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.mcap") && e.contains("not an MCAP file"), "{e}");
}

#[test]
fn render_writes_a_gif_and_a_png_sequence() {
    let dir = crate::scratch("record-render");
    let path = dir.join("r.mcap");
    write(&path, &record_episodes("levels/exp3.ron", 2, 12));
    let gif = dir.join("ep.gif");
    let o = bge(&["render", path.to_str().unwrap(), "--episode", "1", "--out", gif.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&gif).unwrap();
    assert!(bytes.starts_with(b"GIF89a"));
    let pngs = dir.join("frames");
    let o = bge(&["render", path.to_str().unwrap(), "--view", "agent", "--out", pngs.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = crate::load_png(&pngs.join("frame_0000.png")).unwrap();
    assert_eq!((f.0, f.1), (336, 336));
    let o = bge(&["render", path.to_str().unwrap(), "--episode", "9", "--out", gif.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no episode 9"));
}

/// Every frame of a GIF, composed as a viewer shows it (each frame's rectangle drawn over
/// the one before: BGE writes only what changed), as RGB.
fn gif_frames(path: &std::path::Path) -> Vec<Vec<u8>> {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut dec = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let (w, h) = (dec.width() as usize, dec.height() as usize);
    let palette = dec.global_palette().unwrap().to_vec();
    let mut canvas = vec![0u8; w * h * 3];
    let mut out = Vec::new();
    while let Some(f) = dec.read_next_frame().unwrap() {
        let (l, t, fw) = (f.left as usize, f.top as usize, f.width as usize);
        for (i, &ix) in f.buffer.iter().enumerate() {
            let (x, y) = (l + i % fw, t + i / fw);
            canvas[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&palette[3 * ix as usize..3 * ix as usize + 3]);
        }
        out.push(canvas.clone());
    }
    out
}

#[test]
fn a_gif_shows_every_frame_the_png_sequence_shows() {
    let dir = crate::scratch("record-gif-frames");
    let path = dir.join("r.mcap");
    write(&path, &record_episodes("levels/exp3.ron", 1, 40));
    for (view, extra) in [("full", vec!["--side", "200"]), ("agent", vec!["--scale", "2"])] {
        let gif = dir.join(format!("{view}.gif"));
        let pngs = dir.join(view);
        for out in [&gif, &pngs] {
            let mut args = vec!["render", path.to_str().unwrap(), "--view", view, "--out", out.to_str().unwrap()];
            args.extend(&extra);
            let o = bge(&args);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let frames = gif_frames(&gif);
        assert!(frames.len() > 10, "{view}: {} frames", frames.len());
        for (k, f) in frames.iter().enumerate() {
            let (w, h, png) = crate::load_png(&pngs.join(format!("frame_{k:04}.png"))).unwrap();
            assert_eq!((w, h), (if view == "full" { 200 } else { 168 }, if view == "full" { 200 } else { 168 }));
            assert!(f == &png, "{view}: GIF frame {k} differs from its PNG");
        }
    }
}

#[test]
fn ctrl_c_and_sigterm_finish_the_recording() {
    for signal in ["INT", "TERM"] {
        let dir = crate::scratch(&format!("record-sig{signal}"));
        let path = dir.join("long.mcap");
        let child = Command::new(env!("CARGO_BIN_EXE_bge"))
            .args(["eval", "levels/exp3.ron", "--episodes", "1000000", "--no-baseline", "--jobs", "2", "--record", path.to_str().unwrap()])
            .current_dir(repo(""))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Wait until episodes are being written, then interrupt.
        let t0 = std::time::Instant::now();
        while std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < 2_000_000 {
            assert!(t0.elapsed().as_secs() < 120, "the recording never grew");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let kill = Command::new("kill").args([&format!("-{signal}"), &child.id().to_string()]).status().unwrap();
        assert!(kill.success());
        let out = child.wait_with_output().unwrap();
        assert_eq!(out.status.code(), Some(130), "SIG{signal}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(String::from_utf8_lossy(&out.stderr).contains("(interrupted)"));
        // A finished file: summary and index present, every episode complete.
        let rec = Recording::open(&path).unwrap();
        assert!(!rec.truncated, "SIG{signal} finished the file");
        assert!(!rec.episodes.is_empty());
        assert!(rec.episodes.iter().all(|e| e.header.outcome.is_some()));
        let bytes = std::fs::read(&path).unwrap();
        assert!(bge::record::read::chunk_times(&bytes).is_some());
    }
}

/// What a JSON reader whose numbers are f64 (JavaScript's `JSON.parse`, so Foxglove's and
/// Lichtblick's) makes of `v`, written back as `JSON.stringify` writes it: every number
/// becomes the nearest f64, integral ones printed as integers.
fn through_f64(v: &mut serde_json::Value) {
    use serde_json::Value;
    match v {
        Value::Number(n) => {
            let f = n.as_f64().unwrap();
            *v = if f.fract() == 0.0 && f.abs() < 1.8e19 { if f < 0.0 { Value::from(f as i64) } else { Value::from(f as u64) } } else { Value::from(f) };
        }
        Value::Array(xs) => xs.iter_mut().for_each(through_f64),
        Value::Object(m) => m.values_mut().for_each(through_f64),
        _ => {}
    }
}

/// Every JSON message of a recording edited by `f`.
fn every_json(f: impl Fn(&str, &mut serde_json::Value)) -> impl FnMut(&str, &[u8]) -> Option<Vec<u8>> {
    move |topic, data| {
        if !topic.starts_with("/bge/") || topic == "/bge/obs" || topic == "/bge/scene" {
            return Some(data.to_vec());
        }
        let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
        f(topic, &mut v);
        Some(serde_json::to_vec(&v).unwrap())
    }
}

#[test]
fn seeds_above_2_pow_53_survive_a_json_reader_with_f64_numbers() {
    let dir = crate::scratch("record-wide-seed");
    let good = dir.join("good.mcap");
    // An episode seed and a level seed that f64 cannot hold (2^53 + 1 is the least).
    let seeds = [12035550249420947055u64, (1 << 53) + 1];
    let level_seed = u64::MAX - 58;
    let mut env = env_for("levels/exp3.ron", &[&format!("seed={level_seed}"), "max_timesteps=30"]);
    let mut rec = EpisodeRecorder::new(&env, "random", None);
    let mut eps = Vec::new();
    for seed in seeds {
        env.reset(Some(seed)).unwrap();
        rec.after_reset(&mut env, Some(seed));
        let mut rng = action_rng(seed);
        while !env.needs_reset() {
            let r = env.step(rng.random_range(0..4)).unwrap();
            rec.after_step(&mut env, &r.record);
        }
        eps.push(rec.take_finished().unwrap());
    }
    write(&good, &eps);
    let verify = |p: &std::path::Path| {
        let o = bge(&["verify", p.to_str().unwrap()]);
        (o.status.code(), String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr))
    };
    let (code, out) = verify(&good);
    assert!(code == Some(0) && out.contains("identical: 2 episodes"), "{out}");
    // Every JSON message read and written back with f64 numbers: the seeds are text, kept
    // exact, and the file still verifies.
    let js = dir.join("js.mcap");
    crate::harden::forge(&good, &js, every_json(|_, v| through_f64(v)), crate::harden::keep_attachments);
    let read = Recording::open(&js).unwrap();
    assert_eq!(read.episodes.iter().map(|e| e.header.seed.unwrap()).collect::<Vec<_>>(), seeds);
    assert!(read.episodes.iter().all(|e| e.header.config.seed == level_seed));
    let (code, out) = verify(&js);
    assert!(code == Some(0) && out.contains("identical: 2 episodes"), "{out}");
    // The first format's numbers still read and verify ...
    let as_number = |topic: &str, v: &mut serde_json::Value| {
        if topic == "/bge/episode" {
            v["seed"] = v["seed"].as_str().unwrap().parse::<u64>().unwrap().into();
            v["config"]["seed"] = v["config"]["seed"].as_str().unwrap().parse::<u64>().unwrap().into();
        }
    };
    let old = dir.join("old.mcap");
    crate::harden::forge(&good, &old, every_json(as_number), crate::harden::keep_attachments);
    let (code, out) = verify(&old);
    assert!(code == Some(0) && out.contains("identical: 2 episodes"), "{out}");
    // ... but through an f64 reader they are other seeds: another layout, refused.
    let old_js = dir.join("old-js.mcap");
    crate::harden::forge(
        &good,
        &old_js,
        every_json(|t, v| {
            as_number(t, v);
            through_f64(v)
        }),
        crate::harden::keep_attachments,
    );
    let (code, out) = verify(&old_js);
    assert_eq!(code, Some(1), "{out}");
}

#[test]
fn the_first_format_fixture_still_verifies_and_renders() {
    let fixture = repo("tests/fixtures/recording_v1.mcap");
    let o = bge(&["verify", fixture.to_str().unwrap()]);
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let rec = Recording::open(&fixture).unwrap();
    assert!(rec.episodes.iter().all(|e| e.header.seed.is_some()), "the fixture's numeric seeds read");
    let gif = crate::scratch("record-v1-render").join("v1.gif");
    let o = bge(&["render", fixture.to_str().unwrap(), "--out", gif.to_str().unwrap()]);
    assert!(o.status.success() && std::fs::metadata(&gif).unwrap().len() > 0, "{}", String::from_utf8_lossy(&o.stderr));
}
