//! Issue 34, "nothing lost, nothing forged": a killed or starved recorder keeps every
//! complete episode, a failed command changes no file, the atomic write cannot be
//! redirected, no special file hangs a command, file text is escaped on the terminal, the
//! model check believes no metadata, and `bge verify` checks every claim of a recording.

use crate::repo;
use bge::record::read::Recording;
use bge::record::{EpisodeRecorder, RecordSink, RecordedEpisode, Recorder};
use rand::Rng;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn bge(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bge")).args(args).current_dir(repo("")).output().expect("run bge")
}

fn texts(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `n` random-action episodes of a level, each ended by the level (truncated at
/// `max_steps` at the latest).
fn record_episodes(level: &str, n: u64, max_steps: usize) -> Vec<RecordedEpisode> {
    let mut env = crate::env_for(level, &[&format!("max_timesteps={max_steps}")]);
    let mut rec = EpisodeRecorder::new(&env, "random", None);
    let mut out = Vec::new();
    for e in 0..n {
        env.reset(Some(70 + e)).unwrap();
        rec.after_reset(&mut env, Some(70 + e));
        let mut rng = bge::eval::action_rng(70 + e);
        while !env.needs_reset() {
            let r = env.step(rng.random_range(0..4)).unwrap();
            rec.after_step(&mut env, &r.record);
        }
        out.push(rec.take_finished().or_else(|| rec.take_partial()).unwrap());
    }
    out
}

/// A file in memory that keeps a copy of what it held at chosen moments: what a file on
/// disk would hold if its writer were killed then (what the writer's own buffer held is
/// lost with it), or a file system that fills up after `room` bytes.
#[derive(Clone, Default)]
struct MemFile {
    inner: Arc<Mutex<MemInner>>,
}

#[derive(Default)]
struct MemInner {
    bytes: Vec<u8>,
    pos: usize,
    /// Episodes the recorder had written when each snapshot was taken, and the bytes.
    snapshots: Vec<(u64, Vec<u8>)>,
    episodes_done: u64,
    writes: usize,
    room: Option<usize>,
}

impl Write for MemFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut m = self.inner.lock().unwrap();
        m.writes += 1;
        // A kill before this write: the file as it is now.
        let snap = (m.episodes_done, m.bytes.clone());
        m.snapshots.push(snap);
        let mut n = buf.len();
        if let Some(room) = m.room {
            let free = room.saturating_sub(m.pos);
            if free == 0 {
                return Err(std::io::Error::from(std::io::ErrorKind::StorageFull));
            }
            n = n.min(free);
        }
        let end = m.pos + n;
        if m.bytes.len() < end {
            m.bytes.resize(end, 0);
        }
        let pos = m.pos;
        m.bytes[pos..end].copy_from_slice(&buf[..n]);
        m.pos = end;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for MemFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let mut m = self.inner.lock().unwrap();
        let len = m.bytes.len() as i64;
        let p = match to {
            SeekFrom::Start(p) => p as i64,
            SeekFrom::End(d) => len + d,
            SeekFrom::Current(d) => m.pos as i64 + d,
        };
        m.pos = p.max(0) as usize;
        Ok(m.pos as u64)
    }
}

#[test]
fn a_recording_cut_at_any_write_keeps_every_episode_written_before() {
    // Every moment a killed recorder could leave: before each write the file reached the
    // disk with. Each reads, holds every episode submitted before, complete, and says it
    // is cut; one cut inside an unfinished chunk (its placeholder length) says so.
    let eps = record_episodes("levels/exp3.ron", 6, 150);
    let file = MemFile::default();
    let path = PathBuf::from("mem.mcap");
    let mut r = Recorder::on_sink(&path, Box::new(file.clone()) as Box<dyn RecordSink>).unwrap();
    for (i, e) in eps.iter().enumerate() {
        r.submit(i as u64, e.clone()).unwrap();
        file.inner.lock().unwrap().episodes_done = i as u64 + 1;
    }
    r.finish().unwrap();
    let whole = Recording::from_bytes(&path, &file.inner.lock().unwrap().bytes).unwrap();
    assert!(!whole.truncated && whole.cut.is_none() && whole.episodes.len() == 6);
    let snapshots = std::mem::take(&mut file.inner.lock().unwrap().snapshots);
    assert!(snapshots.len() > 30, "{} writes", snapshots.len());
    let (mut unfinished, mut checked) = (0, 0);
    for (done, bytes) in &snapshots {
        if *done == 0 {
            continue; // before the first episode: nothing to keep
        }
        let rec = Recording::from_bytes(&path, bytes).unwrap_or_else(|e| panic!("cut at byte {} of {}: {e}", bytes.len(), whole.episodes.len()));
        assert!(rec.truncated, "a cut file says so");
        let cut = rec.cut.clone().unwrap();
        unfinished += cut.contains("never finished") as usize;
        assert!(rec.episodes.len() as u64 >= *done, "cut at byte {}: {} episodes read, {done} were written", bytes.len(), rec.episodes.len());
        for k in 0..*done as usize {
            assert_eq!(rec.episodes[k], whole.episodes[k], "cut at byte {}: episode {k}", bytes.len());
        }
        let v = bge::verify::resimulate(&rec).unwrap();
        assert!(v.is_ok(), "cut at byte {}: {v:?}", bytes.len());
        checked += 1;
    }
    assert!(checked > 20 && unfinished > 5, "{checked} cuts checked, {unfinished} inside an unfinished chunk");
}

#[test]
fn a_full_disk_is_named_and_keeps_the_episodes_before_it() {
    let eps = record_episodes("levels/exp3.ron", 8, 150);
    let file = MemFile::default();
    file.inner.lock().unwrap().room = Some(600_000);
    let path = PathBuf::from("/media/small/full.mcap");
    let mut r = Recorder::on_sink(&path, Box::new(file.clone()) as Box<dyn RecordSink>).unwrap();
    let mut written = 0;
    let err = loop {
        match r.submit(written, eps[written as usize % eps.len()].clone()) {
            Ok(()) => written += 1,
            Err(e) => break e.to_string(),
        }
        assert!(written < 200, "the disk never filled");
    };
    assert_eq!(err, "no space left on /media/small/full.mcap (the file system is full)");
    drop(r);
    let bytes = file.inner.lock().unwrap().bytes.clone();
    let rec = Recording::from_bytes(&path, &bytes).unwrap();
    assert!(rec.truncated && rec.episodes.len() as u64 >= written && written > 0, "{} read, {written} written", rec.episodes.len());
    let v = bge::verify::resimulate(&rec).unwrap();
    assert!(v.is_ok(), "{v:?}");
}

/// Waits for a child for at most `secs`; kills it (by its pid) and fails if it hangs.
fn wait_or_kill(mut child: std::process::Child, secs: u64, what: &str) -> Output {
    let t0 = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if t0.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {secs} s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_recorder_killed_by_sigkill_keeps_its_complete_episodes() {
    let dir = crate::scratch("harden-kill");
    for (n, at) in [150_000u64, 1_200_000, 4_000_000].into_iter().enumerate() {
        let path = dir.join(format!("killed{n}.mcap"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_bge"))
            .args(["eval", "levels/exp3.ron", "--episodes", "1000000", "--no-baseline", "--jobs", "2", "--record", s(&path)])
            .current_dir(repo(""))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        while std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < at {
            assert!(t0.elapsed().as_secs() < 120, "the recording never grew to {at} bytes");
            std::thread::sleep(Duration::from_millis(5));
        }
        // SIGKILL, to this child's pid only.
        child.kill().unwrap();
        child.wait().unwrap();
        let rec = Recording::open(&path).unwrap_or_else(|e| panic!("killed at {at} bytes: {e}"));
        assert!(rec.truncated && rec.cut.is_some(), "killed at {at} bytes");
        assert!(!rec.episodes.is_empty());
        let complete = rec.episodes.iter().filter(|e| e.header.outcome.is_some()).count();
        assert!(complete + 1 >= rec.episodes.len(), "every episode but the last is whole");
        let (out, err) = texts(&bge(&["verify", s(&path)]));
        assert!(out.contains("identical") && err.contains("ends"), "killed at {at} bytes: {out}{err}");
        let ix = bge::record::read::IndexedRecording::open(&path).unwrap();
        assert_eq!(ix.episodes.len(), rec.episodes.len());
        assert_eq!(ix.load(0).unwrap(), rec.episodes[0]);
        let o = bge(&["render", s(&path), "--view", "agent", "--scale", "1", "--out", s(&dir.join(format!("frames{n}")))]);
        assert!(o.status.success(), "{}", texts(&o).1);
    }
}

#[test]
fn a_full_file_system_stops_the_recorder_with_its_name() {
    // A 2 MiB tmpfs in a user and mount namespace of its own (no root needed; it goes
    // with the shell).
    let dir = crate::scratch("harden-tmpfs");
    let small = dir.join("small");
    std::fs::create_dir_all(&small).unwrap();
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let target = small.join("rec.mcap");
    let script = format!(
        "mount -t tmpfs -o size=2m none {small} || exit 99; {bge} eval levels/exp3.ron --episodes 2000 --no-baseline --jobs 1 --record {target} 2>{out}/err; echo $? >{out}/code; cp {target} {out}/rec.mcap",
        small = s(&small),
        bge = env!("CARGO_BIN_EXE_bge"),
        target = s(&target),
        out = s(&out)
    );
    let o = Command::new("unshare").args(["--user", "--map-root-user", "--mount", "sh", "-c", &script]).current_dir(repo("")).output();
    let Some(o) = o.ok().filter(|o| o.status.code() != Some(99)) else {
        eprintln!("skipped: no user and mount namespaces here (the full disk is still tested through a failing writer)");
        return;
    };
    assert!(o.status.success(), "{}", texts(&o).1);
    let code = std::fs::read_to_string(out.join("code")).unwrap();
    let err = std::fs::read_to_string(out.join("err")).unwrap();
    assert_eq!(code.trim(), "1", "{err}");
    assert!(err.contains(&format!("no space left on {}", s(&target))), "{err}");
    let copy = out.join("rec.mcap");
    let rec = Recording::open(&copy).unwrap();
    assert!(rec.truncated && rec.episodes.len() > 1, "{} episodes", rec.episodes.len());
    let (stdout, stderr) = texts(&bge(&["verify", s(&copy)]));
    assert!(stdout.contains("identical"), "{stdout}{stderr}");
}

#[test]
fn a_failed_run_leaves_every_file_as_it_was() {
    let dir = crate::scratch("harden-failed");
    let keep = b"an earlier recording, precious";
    let rec = dir.join("old.mcap");
    let level = dir.join("lvl.ron");
    std::fs::copy(repo("levels/exp3.ron"), &level).unwrap();
    let level_text = std::fs::read(&level).unwrap();
    let check = |what: &str, o: Output, files: &[(&Path, &[u8])]| {
        assert_eq!(o.status.code(), Some(1), "{what}: {}", texts(&o).1);
        for (f, want) in files {
            assert_eq!(std::fs::read(f).unwrap(), *want, "{what}: {} changed", f.display());
        }
        texts(&o).1
    };
    for (what, policy) in [
        ("a missing model", "no/such.onnx"),
        ("a refused model", "tests/fixtures/wrong_shape.onnx"),
        ("a model for another level", "models/exp2_distilled.onnx"),
    ] {
        std::fs::write(&rec, keep).unwrap();
        let o = bge(&["eval", s(&level), "--policy", policy, "--episodes", "2", "--no-baseline", "--record", s(&rec)]);
        check(what, o, &[(&rec, keep)]);
    }
    // A bad output found before any episode: the recording is not touched either.
    let o = bge(&["eval", s(&level), "--episodes", "2", "--no-baseline", "--record", s(&rec), "--json", s(&dir.join("no/such/dir/r.json"))]);
    let err = check("a bad --json", o, &[(&rec, keep)]);
    assert!(err.contains("r.json"), "{err}");
    let o = bge(&["eval", s(&level), "--episodes", "2", "--no-baseline", "--record", s(&rec), "--csv", s(&dir)]);
    check("a folder as --csv", o, &[(&rec, keep)]);
    // The same file as the level and an output, however it is spelled.
    let dotted = format!("{}/./lvl.ron", s(&dir));
    for flag in ["--json", "--csv", "--record"] {
        let o = bge(&["eval", s(&level), "--episodes", "1", "--no-baseline", flag, &dotted]);
        let err = check(flag, o, &[(&level, &level_text)]);
        assert!(err.contains("same file") && err.contains(flag), "{flag}: {err}");
    }
    let link = dir.join("link.ron");
    std::os::unix::fs::symlink(&level, &link).unwrap();
    let o = bge(&["eval", s(&level), "--episodes", "1", "--no-baseline", "--json", s(&link)]);
    check("a symlink to the level", o, &[(&level, &level_text)]);
    let model = dir.join("m.onnx");
    std::fs::copy(repo("tests/fixtures/ppo_gray.onnx"), &model).unwrap();
    let model_bytes = std::fs::read(&model).unwrap();
    let o = bge(&["eval", s(&level), "--policy", s(&model), "--any-level", "--episodes", "1", "--no-baseline", "--record", s(&model)]);
    check("the model as --record", o, &[(&model, &model_bytes)]);
    let j = dir.join("r.json");
    let o = bge(&["eval", s(&level), "--episodes", "1", "--no-baseline", "--json", s(&j), "--csv", s(&j)]);
    let err = check("--json and --csv the same", o, &[]);
    assert!(err.contains("same file"), "{err}");
    assert!(!j.exists());
    // A run interrupted before its first episode leaves the old recording too; a run
    // that records replaces it.
    std::fs::write(&rec, keep).unwrap();
    let o = bge(&["eval", s(&level), "--episodes", "2", "--no-baseline", "--record", s(&rec)]);
    assert!(o.status.success(), "{}", texts(&o).1);
    assert_eq!(Recording::open(&rec).unwrap().episodes.len(), 2);
}

#[test]
fn the_atomic_write_does_not_follow_a_planted_symlink() {
    let dir = crate::scratch("harden-symlink");
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, b"not yours").unwrap();
    let target = dir.join("out.json");
    // The names the temp file used to have (`.NAME.tmpPID`), and a few guesses more.
    let pid = std::process::id();
    for name in [format!(".out.json.tmp{pid}"), ".out.json.tmp".into(), format!(".out.json.{pid}.tmp")] {
        std::os::unix::fs::symlink(&victim, dir.join(name)).unwrap();
    }
    for round in 0..20 {
        bge::util::write_atomic(&target, format!("round {round}").as_bytes()).unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"not yours");
        assert_eq!(std::fs::read_to_string(&target).unwrap(), format!("round {round}"));
    }
    // Nothing left beside it but the planted links.
    let left: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(left.len(), 5, "{left:?}");
    // The temp names are not predictable: two writers of one target in one process draw
    // different ones, and none holds the pid.
    let a = bge::util::AtomicFile::create(&target).unwrap();
    let b = bge::util::AtomicFile::create(&target).unwrap();
    let temps: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".out.json.") && n.ends_with(".tmp") && std::fs::symlink_metadata(dir.join(n)).unwrap().is_file())
        .collect();
    assert_eq!(temps.len(), 2, "{temps:?}");
    assert!(temps.iter().all(|n| !n.contains(&pid.to_string()) && n.len() == ".out.json.".len() + 16 + 4), "{temps:?}");
    drop((a, b));
}

#[test]
fn a_fifo_as_any_input_is_refused_without_hanging() {
    let dir = crate::scratch("harden-fifo");
    let fifo = dir.join("pipe.ron");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    let link = dir.join("link.onnx");
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    let f = s(&fifo);
    let out = dir.join("out");
    let mut cases: Vec<Vec<&str>> = vec![
        vec!["level", "check", f],
        vec!["verify", f],
        vec!["model", "info", f],
        vec!["model", "info", s(&link)],
        vec!["model", "info", "tests/fixtures/ppo_gray.onnx", "--level", f],
        vec!["render", f, "--out", s(&out)],
        vec!["eval", f, "--episodes", "1"],
        vec!["eval", "levels/exp3.ron", "--policy", s(&link), "--episodes", "1"],
        vec!["obs", f, "--out", s(&out)],
    ];
    if cfg!(feature = "window") {
        cases.push(vec!["replay", f]); // a build without the window says so instead
    }
    for args in cases {
        let child = Command::new(env!("CARGO_BIN_EXE_bge")).args(&args).current_dir(repo("")).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let o = wait_or_kill(child, 30, &format!("{args:?}"));
        let err = texts(&o).1;
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("FIFO") && (err.contains("pipe.ron") || err.contains("link.onnx")), "{args:?}: {err}");
    }
}

#[test]
fn text_from_files_is_escaped_on_the_terminal() {
    let dir = crate::scratch("harden-escape");
    let level = dir.join("esc.ron");
    let text = std::fs::read_to_string(repo("levels/exp3.ron")).unwrap();
    // The name holds a raw ESC, CR and LF (a RON string may).
    let named = regex_free_rename(&text, "exp3", "x\u{1b}[2J\rforged: ok\nline");
    std::fs::write(&level, named).unwrap();
    for args in [vec!["level", "check", s(&level)], vec!["eval", s(&level), "--episodes", "1", "--no-baseline"]] {
        let o = bge(&args);
        let (out, err) = texts(&o);
        assert!(o.status.success(), "{args:?}: {err}");
        let all = out.clone() + &err;
        assert!(!all.contains('\u{1b}') && !all.contains('\r'), "{args:?}: {all:?}");
        assert!(out.contains("x\\u{1b}[2J\\rforged: ok\\nline"), "{args:?}: {out}");
    }
    // A model's metadata, with ESC, CR and LF, as `model info` shows it.
    let model = dir.join("meta.onnx");
    let mut bytes = std::fs::read(repo("tests/fixtures/ppo_gray.onnx")).unwrap();
    bytes.extend(metadata_entry("note", "\u{1b}]0;owned\u{7}\r\nbge.level = forged"));
    std::fs::write(&model, bytes).unwrap();
    let o = bge(&["model", "info", s(&model)]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    assert!(!out.contains('\u{1b}') && !out.contains('\r') && !out.contains('\u{7}'), "{out:?}");
    assert!(out.contains("note = \\u{1b}]0;owned\\u{7}\\r\\nbge.level = forged"), "{out}");
    assert!(!out.lines().any(|l| l.starts_with("bge.level")), "no forged line: {out}");
}

/// The level text with its name replaced (the RON string `"exp3"`).
fn regex_free_rename(text: &str, from: &str, to: &str) -> String {
    text.replacen(&format!("name: \"{from}\""), &format!("name: \"{to}\""), 1)
}

/// One more `metadata_props` entry of an ONNX ModelProto (field 14), as protobuf bytes to
/// append to a model file: a repeated field may be given again at the end of a message.
fn metadata_entry(key: &str, value: &str) -> Vec<u8> {
    let field = |tag: u8, b: &[u8]| {
        let mut v = vec![(tag << 3) | 2];
        varint(&mut v, b.len() as u64);
        v.extend_from_slice(b);
        v
    };
    let mut entry = field(1, key.as_bytes());
    entry.extend(field(2, value.as_bytes()));
    let mut out = vec![(14 << 3) | 2];
    varint(&mut out, entry.len() as u64);
    out.extend(entry);
    out
}

fn varint(v: &mut Vec<u8>, mut x: u64) {
    while x >= 0x80 {
        v.push((x as u8) | 0x80);
        x >>= 7;
    }
    v.push(x as u8);
}

#[test]
fn the_model_check_believes_no_metadata() {
    let dir = crate::scratch("harden-model");
    let base = std::fs::read(repo("tests/fixtures/ppo_gray.onnx")).unwrap();
    let bare = std::fs::read(repo("tests/fixtures/ppo_nometa.onnx")).unwrap();
    let write = |name: &str, bytes: Vec<u8>| {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let dup = write("dup.onnx", [base.clone(), metadata_entry("bge.level", "exp3")].concat());
    let algo = write("algo.onnx", [bare.clone(), metadata_entry("bge.algo", "sac")].concat());
    for (p, want) in [(&dup, "metadata `bge.level`: given 2 times"), (&algo, "metadata `bge.algo`: `sac` is not one of ppo, a2c, dqn")] {
        for args in [vec!["model", "info", s(p), "--level", "levels/exp3.ron"], vec!["eval", "levels/exp3.ron", "--policy", s(p), "--episodes", "1"]] {
            let o = bge(&args);
            let (out, err) = texts(&o);
            assert_eq!(o.status.code(), Some(1), "{args:?}: {out}{err}");
            assert!(err.contains(want) && !out.contains("fits"), "{args:?}: {err}");
        }
    }
    // A model whose logits are declared [batch, 6], for levels of 4 actions.
    let six = write("six.onnx", six_logits_model());
    let o = bge(&["model", "info", s(&six), "--level", "levels/exp3.ron"]);
    let (out, err) = texts(&o);
    assert_eq!(o.status.code(), Some(1), "{out}{err}");
    assert!(!out.contains("fits") && err.contains("logits") && err.contains("4 actions"), "{out}{err}");
    // Without --level it is only shown; the shipped fixture still fits.
    assert!(bge(&["model", "info", s(&six)]).status.success());
    let o = bge(&["model", "info", "tests/fixtures/ppo_gray.onnx", "--level", "levels/exp3.ron"]);
    assert!(o.status.success() && texts(&o).0.contains("fits"), "{}", texts(&o).1);
}

/// A tiny valid model: `obs` uint8 [batch, 4, 84, 84] → mean over the image → a [4, 6]
/// matrix → `logits` [batch, 6], with gray metadata: a model for 6 actions.
fn six_logits_model() -> Vec<u8> {
    use prost::Message;
    #[derive(Clone, PartialEq, prost::Message)]
    struct Model {
        #[prost(int64, tag = "1")]
        ir_version: i64,
        #[prost(message, repeated, tag = "8")]
        opset_import: Vec<Opset>,
        #[prost(message, optional, tag = "7")]
        graph: Option<Graph>,
        #[prost(message, repeated, tag = "14")]
        metadata_props: Vec<Entry>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Opset {
        #[prost(string, tag = "1")]
        domain: String,
        #[prost(int64, tag = "2")]
        version: i64,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Entry {
        #[prost(string, tag = "1")]
        key: String,
        #[prost(string, tag = "2")]
        value: String,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Graph {
        #[prost(message, repeated, tag = "1")]
        node: Vec<Node>,
        #[prost(string, tag = "2")]
        name: String,
        #[prost(message, repeated, tag = "5")]
        initializer: Vec<Tensor>,
        #[prost(message, repeated, tag = "11")]
        input: Vec<Value>,
        #[prost(message, repeated, tag = "12")]
        output: Vec<Value>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Node {
        #[prost(string, repeated, tag = "1")]
        input: Vec<String>,
        #[prost(string, repeated, tag = "2")]
        output: Vec<String>,
        #[prost(string, tag = "4")]
        op_type: String,
        #[prost(message, repeated, tag = "5")]
        attribute: Vec<Attr>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Attr {
        #[prost(string, tag = "1")]
        name: String,
        #[prost(int64, tag = "3")]
        i: i64,
        #[prost(int64, repeated, tag = "8")]
        ints: Vec<i64>,
        #[prost(int32, tag = "20")]
        r#type: i32,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Tensor {
        #[prost(int64, repeated, tag = "1")]
        dims: Vec<i64>,
        #[prost(int32, tag = "2")]
        data_type: i32,
        #[prost(string, tag = "8")]
        name: String,
        #[prost(bytes = "vec", tag = "9")]
        raw_data: Vec<u8>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Value {
        #[prost(string, tag = "1")]
        name: String,
        #[prost(message, optional, tag = "2")]
        r#type: Option<Type>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Type {
        #[prost(message, optional, tag = "1")]
        tensor_type: Option<TensorType>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct TensorType {
        #[prost(int32, tag = "1")]
        elem_type: i32,
        #[prost(message, optional, tag = "2")]
        shape: Option<Shape>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Shape {
        #[prost(message, repeated, tag = "1")]
        dim: Vec<Dim>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    struct Dim {
        #[prost(int64, tag = "1")]
        dim_value: i64,
        #[prost(string, tag = "2")]
        dim_param: String,
    }
    let dim = |v: i64| if v < 0 { Dim { dim_value: 0, dim_param: "batch".into() } } else { Dim { dim_value: v, dim_param: String::new() } };
    let value = |name: &str, elem: i32, dims: &[i64]| Value {
        name: name.into(),
        r#type: Some(Type { tensor_type: Some(TensorType { elem_type: elem, shape: Some(Shape { dim: dims.iter().map(|&d| dim(d)).collect() }) }) }),
    };
    let ints = |name: &str, v: &[i64]| Attr { name: name.into(), i: 0, ints: v.to_vec(), r#type: 7 };
    let int = |name: &str, v: i64| Attr { name: name.into(), i: v, ints: vec![], r#type: 2 };
    let node = |op: &str, i: &[&str], o: &str, attribute: Vec<Attr>| Node {
        input: i.iter().map(|s| s.to_string()).collect(),
        output: vec![o.into()],
        op_type: op.into(),
        attribute,
    };
    let w: Vec<u8> = (0..24).flat_map(|k| (k as f32 * 0.01).to_le_bytes()).collect();
    let graph = Graph {
        node: vec![
            node("Cast", &["obs"], "x", vec![int("to", 1)]),
            node("ReduceMean", &["x"], "m", vec![ints("axes", &[2, 3]), int("keepdims", 0)]),
            node("MatMul", &["m", "w"], "logits", vec![]),
        ],
        name: "six".into(),
        initializer: vec![Tensor { dims: vec![4, 6], data_type: 1, name: "w".into(), raw_data: w }],
        input: vec![value("obs", 2, &[-1, 4, 84, 84])],
        output: vec![value("logits", 1, &[-1, 6])],
    };
    let meta = [("bge.algo", "ppo"), ("bge.obs", r#"{"history_len":4,"grayscale":true,"transpose":true,"act_repeat":4}"#)];
    Model {
        ir_version: 8,
        opset_import: vec![Opset { domain: String::new(), version: 13 }],
        graph: Some(graph),
        metadata_props: meta.iter().map(|(k, v)| Entry { key: (*k).into(), value: (*v).into() }).collect(),
    }
    .encode_to_vec()
}

/// A recording rewritten message by message: `edit` gets each message's topic and bytes and
/// returns the bytes to write (None: left out); `attach` may change each attachment's name
/// and text. Channels, schemas, times and order are kept: a forgery made with BGE's own
/// file format, not damage.
pub(crate) fn forge(from: &Path, to: &Path, mut edit: impl FnMut(&str, &[u8]) -> Option<Vec<u8>>, mut attach: impl FnMut(&str, &[u8]) -> (String, Vec<u8>)) {
    let bytes = std::fs::read(from).unwrap();
    let mut w =
        mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd)).create(std::io::BufWriter::new(std::fs::File::create(to).unwrap())).unwrap();
    for rec in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Attachment { header, data, .. } = rec.unwrap() {
            let (name, data) = attach(&header.name, &data);
            let a = mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name,
                media_type: header.media_type.clone(),
                data: std::borrow::Cow::Owned(data),
            };
            w.attach(&a).unwrap();
        }
    }
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if let Some(data) = edit(&m.channel.topic, &m.data) {
            w.write(&mcap::Message {
                channel: m.channel.clone(),
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: std::borrow::Cow::Owned(data),
            })
            .unwrap();
        }
    }
    w.finish().unwrap();
}

/// `edit` applied to the JSON of the messages of `topic` whose `episode` is `episode`
/// (None: every one), the others kept.
fn json_edit(topic: &'static str, episode: Option<u64>, mut f: impl FnMut(&mut serde_json::Value)) -> impl FnMut(&str, &[u8]) -> Option<Vec<u8>> {
    move |t, data| {
        if t != topic {
            return Some(data.to_vec());
        }
        let mut v: serde_json::Value = serde_json::from_slice(data).unwrap();
        if episode.is_none_or(|e| v["episode"] == e) {
            f(&mut v);
        }
        Some(serde_json::to_vec(&v).unwrap())
    }
}

pub(crate) fn keep_attachments(name: &str, data: &[u8]) -> (String, Vec<u8>) {
    (name.to_owned(), data.to_vec())
}

#[test]
fn verify_refuses_every_forgery_of_a_good_recording() {
    let dir = crate::scratch("harden-forge");
    let good = dir.join("good.mcap");
    let o =
        bge(&["eval", "levels/exp3.ron", "--episodes", "3", "--seed", "5", "--no-baseline", "--jobs", "1", "--set", "max_timesteps=120", "--record", s(&good)]);
    assert!(o.status.success(), "{}", texts(&o).1);
    let o = bge(&["verify", s(&good), "--policy", "random"]);
    let (out, err) = texts(&o);
    assert!(o.status.success() && out.contains("identical: 3 episodes") && out.contains("actions is the policy's"), "{out}{err}");
    // A copy through the forger, unchanged, still verifies: what fails below is the edit.
    let same = dir.join("same.mcap");
    forge(&good, &same, |_, d| Some(d.to_vec()), keep_attachments);
    let o = bge(&["verify", s(&same), "--policy", "random"]);
    assert!(o.status.success(), "{}", texts(&o).0);
    let exp1 = std::fs::read(repo("levels/exp1.ron")).unwrap();
    let header = |f: fn(&mut serde_json::Value)| json_edit("/bge/episode", Some(1), f);
    let mut n = 0;
    let mut case = |name: &str,
                    edit: &mut dyn FnMut(&str, &[u8]) -> Option<Vec<u8>>,
                    attach: &mut dyn FnMut(&str, &[u8]) -> (String, Vec<u8>),
                    policy: Option<&str>,
                    want: &str| {
        n += 1;
        let path = dir.join(format!("forged{n}.mcap"));
        forge(&good, &path, edit, attach);
        let mut args = vec!["verify", s(&path)];
        if let Some(p) = policy {
            args.extend(["--policy", p]);
        }
        let o = bge(&args);
        let (out, err) = texts(&o);
        assert!(!out.contains("identical"), "{name}: {out}{err}");
        assert_eq!(o.status.code(), Some(1), "{name}: {out}{err}");
        assert!((out.clone() + &err).contains(want), "{name}: wanted {want:?} in {out}{err}");
    };
    let mut keep = keep_attachments;
    // The layout: headers deleted, numbered twice, numbered out of order; a step moved.
    case(
        "a header deleted",
        &mut |t: &str, d: &[u8]| {
            let v: serde_json::Value = if t == "/bge/episode" { serde_json::from_slice(d).unwrap() } else { serde_json::Value::Null };
            (v["episode"] != 1).then(|| d.to_vec())
        },
        &mut keep,
        None,
        "comes after the header of episode 0",
    );
    case("every header numbered 0", &mut json_edit("/bge/episode", None, |v| v["episode"] = 0.into()), &mut keep, None, "episode header 1 is numbered 0");
    case("headers renumbered", &mut json_edit("/bge/episode", Some(2), |v| v["episode"] = 7.into()), &mut keep, None, "episode header 2 is numbered 7");
    case(
        "a step under another header",
        &mut json_edit("/bge/step", Some(1), |v| {
            if v["step"] == 3 {
                v["episode"] = 2.into()
            }
        }),
        &mut keep,
        None,
        "a bge.Step of episode 2 (step 3) comes after the header of episode 1",
    );
    case(
        "a state under another header",
        &mut json_edit("/bge/state", Some(0), |v| {
            if v["step"] == 9 {
                v["episode"] = 1.into()
            }
        }),
        &mut keep,
        None,
        "a bge.State of episode 1 (step 9) comes after the header of episode 0",
    );
    // Each claim of a header.
    case(
        "outcome",
        &mut header(|v| v["outcome"] = if v["outcome"] == "success" { "failure".into() } else { "success".into() }),
        &mut keep,
        None,
        "the header's outcome is",
    );
    case(
        "return",
        &mut header(|v| v["episode_return"] = (v["episode_return"].as_f64().unwrap() + 1.0).into()),
        &mut keep,
        None,
        "the header's episode_return is",
    );
    case("step count", &mut header(|v| v["steps"] = (v["steps"].as_u64().unwrap() + 5).into()), &mut keep, None, "the header's steps is");
    case("body sizes", &mut header(|v| v["bodies"][1]["half"] = serde_json::json!([1e9, 1e9])), &mut keep, None, "the header's bodies is");
    case("target", &mut header(|v| v["target"][2] = (v["target"][2].as_f64().unwrap() * 3.0).into()), &mut keep, None, "the header's target is");
    case(
        "palette",
        &mut header(|v| v["palette"]["background"][0] = (v["palette"]["background"][0].as_u64().unwrap() ^ 1).into()),
        &mut keep,
        None,
        "the header's palette",
    );
    case("start time", &mut header(|v| v["start_time_ns"] = (v["start_time_ns"].as_u64().unwrap() + 20_000_000).into()), &mut keep, None, "start time");
    case("level name", &mut header(|v| v["level"] = "exp1".into()), &mut keep, None, "the header's level is \"exp1\"");
    case(
        "config",
        &mut header(|v| v["config"]["seed"] = (v["config"]["seed"].as_str().unwrap().parse::<u64>().unwrap() + 1).to_string().into()),
        &mut keep,
        None,
        "the header's config differs from its level attachment's",
    );
    case(
        "max_timesteps below the steps",
        &mut header(|v| v["config"]["max_timesteps"] = 10.into()),
        &mut keep,
        None,
        "episode 1 has more bge.Step messages than its header's max_timesteps allows (11 with the reset's)",
    );
    case(
        "seed",
        &mut header(|v| v["seed"] = (v["seed"].as_str().unwrap().parse::<u64>().unwrap() ^ 1).to_string().into()),
        &mut keep,
        None,
        "episode 1: step 0",
    );
    // The level attachment: swapped for another level under the same name, or the
    // attachment's config changed and renamed to match its text.
    case(
        "attachment swapped",
        &mut |_: &str, d: &[u8]| Some(d.to_vec()),
        &mut |name: &str, _: &[u8]| (name.to_owned(), exp1.clone()),
        None,
        "holds a level whose name and text make",
    );
    let mut renamed = String::new();
    let good_rec = Recording::open(&good).unwrap();
    let att_text = good_rec.attachments.values().next().unwrap().clone();
    let changed = att_text.replacen("max_timesteps: 120", "max_timesteps: 121", 1);
    assert_ne!(changed, att_text, "the attachment holds max_timesteps: 120\n{att_text}");
    let new_name = bge::record::level_attachment_name("exp3", &changed);
    renamed.push_str(&new_name);
    case(
        "attachment config",
        &mut json_edit("/bge/episode", None, move |v| v["level_attachment"] = renamed.clone().into()),
        &mut |_: &str, _: &[u8]| (new_name.clone(), changed.clone().into_bytes()),
        None,
        "the header's config differs from its level attachment's",
    );
    // Steps and frames.
    case(
        "step 0 record",
        &mut json_edit("/bge/step", Some(0), |v| {
            if v["step"] == 0 {
                v["d_gg"] = (v["d_gg"].as_f64().unwrap() + 1.0).into()
            }
        }),
        &mut keep,
        None,
        "episode 0: step 0: the step record differs",
    );
    case(
        "a frame",
        &mut |t: &str, d: &[u8]| {
            if t != "/bge/obs" {
                return Some(d.to_vec());
            }
            use prost::Message;
            let mut img = foxglove::messages::RawImage::decode(d).unwrap();
            let mut px = img.data.to_vec();
            if img.timestamp.as_ref().is_some_and(|t| t.nsec() != 0 || t.sec() != 0) {
                px[100] ^= 0x40;
            }
            img.data = px.into();
            Some(img.encode_to_vec())
        },
        &mut keep,
        None,
        "the observation frame differs",
    );
    // The policy: its identity, and with --policy every action.
    case("policy name", &mut header(|v| v["policy"] = "expert".into()), &mut keep, Some("random"), "the header says the policy is expert; --policy is random");
    case("actions not the policy's", &mut json_edit("/bge/episode", None, |v| v["policy"] = "expert".into()), &mut keep, Some("expert"), "the policy chooses");
    case(
        "policy sha256",
        &mut header(|v| v["policy_sha256"] = "00".repeat(32).into()),
        &mut keep,
        Some("random"),
        "the header says the policy is random (sha256 0000",
    );
    // Frames drawn by another raster (or a header without the stamp, as before stamps) are
    // not compared, and verify says so rather than calling them checked.
    let unstamped = dir.join("unstamped.mcap");
    forge(
        &good,
        &unstamped,
        json_edit("/bge/episode", Some(1), |v| {
            v.as_object_mut().unwrap().remove("raster");
        }),
        keep_attachments,
    );
    let (out, err) = texts(&bge(&["verify", s(&unstamped)]));
    assert!(out.contains("identical: 3 episodes") && out.contains("the observation frames of 1 of the episodes were not compared"), "{out}{err}");
    assert!(!texts(&bge(&["verify", s(&good)])).0.contains("not compared"));
}

#[test]
fn verify_checks_a_models_sha256_and_actions() {
    let dir = crate::scratch("harden-forge-model");
    let good = dir.join("model.mcap");
    let model = "tests/fixtures/ppo_gray.onnx";
    let o = bge(&["eval", "levels/exp3.ron", "--policy", model, "--episodes", "2", "--no-baseline", "--set", "max_timesteps=60", "--record", s(&good)]);
    assert!(o.status.success(), "{}", texts(&o).1);
    let o = bge(&["verify", s(&good), "--policy", model]);
    let (out, err) = texts(&o);
    assert!(o.status.success() && out.contains("actions is the policy's"), "{out}{err}");
    // Another model, or the right one under a forged sha256.
    let o = bge(&["verify", s(&good), "--policy", "tests/fixtures/a2c_gray.onnx"]);
    let (out, err) = texts(&o);
    assert_eq!(o.status.code(), Some(1), "{out}{err}");
    assert!(out.contains("the header says the policy is tests/fixtures/ppo_gray.onnx (sha256"), "{out}");
    let forged = dir.join("sha.mcap");
    forge(&good, &forged, json_edit("/bge/episode", Some(0), |v| v["policy_sha256"] = "ab".repeat(32).into()), keep_attachments);
    let o = bge(&["verify", s(&forged), "--policy", model]);
    assert_eq!(o.status.code(), Some(1));
    assert!(texts(&o).0.contains("episode 0: the header says the policy is"), "{}", texts(&o).0);
    // A sampled run verified as greedy: an action the greedy policy does not choose.
    let sampled = dir.join("sampled.mcap");
    let o = bge(&[
        "eval",
        "levels/exp3.ron",
        "--policy",
        model,
        "--sample",
        "--episodes",
        "2",
        "--no-baseline",
        "--set",
        "max_timesteps=60",
        "--record",
        s(&sampled),
    ]);
    assert!(o.status.success(), "{}", texts(&o).1);
    let o = bge(&["verify", s(&sampled), "--policy", model]);
    assert!(texts(&o).0.contains("the policy chooses"), "{}", texts(&o).0);
    let o = bge(&["verify", s(&sampled), "--policy", model, "--sample"]);
    assert!(o.status.success(), "{}", texts(&o).0);
}

/// A good recording of two random exp3 episodes of at most 40 steps, `DIR/good.mcap`: the
/// file the size tests forge theirs from.
fn two_short_episodes(dir: &Path) -> PathBuf {
    let good = dir.join("good.mcap");
    let o = bge(&["eval", "levels/exp3.ron", "--episodes", "2", "--no-baseline", "--set", "max_timesteps=40", "--record", s(&good)]);
    assert!(o.status.success(), "{}", texts(&o).1);
    good
}

#[test]
fn a_message_larger_than_its_schema_allows_is_refused_before_decoding() {
    // One observation of 16 MB (an 84 × 84 frame is at most 21 KB): refused by its size,
    // before it is decoded or kept, by verify and render alike; a frame of the wrong size
    // for its config is a difference verify names.
    let dir = crate::scratch("harden-sizes");
    let good = two_short_episodes(&dir);
    let with_frame = |name: &str, px: usize| {
        let path = dir.join(name);
        let mut first = true;
        forge(
            &good,
            &path,
            |t, d| {
                if t != "/bge/obs" || !std::mem::take(&mut first) {
                    return Some(d.to_vec());
                }
                use prost::Message;
                let mut img = foxglove::messages::RawImage::decode(d).unwrap();
                img.data = vec![7u8; px].into();
                Some(img.encode_to_vec())
            },
            keep_attachments,
        );
        path
    };
    let huge = with_frame("huge.mcap", 16 << 20);
    assert!(std::fs::metadata(&huge).unwrap().len() < 1 << 20, "zstd makes it small");
    for args in [vec!["verify", s(&huge)], vec!["render", s(&huge), "--out", s(&dir.join("h.gif"))]] {
        let o = bge(&args);
        let (out, err) = texts(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {out}{err}");
        assert!(err.contains("huge.mcap") && err.contains("more than such a message can hold"), "{args:?}: {err}");
    }
    let rgb = with_frame("rgb.mcap", 84 * 84 * 3);
    let o = bge(&["verify", s(&rgb)]);
    let out = texts(&o).0;
    assert_eq!(o.status.code(), Some(1), "{out}");
    assert!(out.contains("episode 0: observation frame 0 has 21168 bytes; its config makes 7056"), "{out}");
}

/// Runs `bge ARGS` and returns its output and its peak resident memory, bytes (its own
/// `wait4` rusage: this child's alone, whatever else the tests run beside it). std has no
/// safe way to read a child's rusage, hence the two unsafe calls.
#[allow(unsafe_code)]
#[allow(clippy::zombie_processes, reason = "wait4 reaps the child by its pid")]
fn bge_peak_rss(args: &[&str]) -> (Output, u64) {
    use std::io::Read;
    let mut child =
        Command::new(env!("CARGO_BIN_EXE_bge")).args(args).current_dir(repo("")).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("run bge");
    // Drained on threads, so a full pipe never blocks the child.
    let (mut so, mut se) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let out = std::thread::spawn(move || {
        let mut v = Vec::new();
        so.read_to_end(&mut v).unwrap();
        v
    });
    let err = std::thread::spawn(move || {
        let mut v = Vec::new();
        se.read_to_end(&mut v).unwrap();
        v
    });
    let mut status = 0i32;
    // SAFETY: a zeroed rusage is a valid value; wait4 waits for this child's pid only.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as libc::pid_t, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as libc::pid_t, "wait4");
    let status = std::os::unix::process::ExitStatusExt::from_raw(status);
    let output = Output { status, stdout: out.join().unwrap(), stderr: err.join().unwrap() };
    (output, usage.ru_maxrss as u64 * 1024)
}

/// A good recording of `level` with `extra` more copies of a message of `topic` written
/// after its first (same channel and time): a file that zstd keeps small whose messages
/// decode to far more.
fn bomb(good: &Path, to: &Path, topic: &str, extra: usize, edit_header: impl Fn(&mut serde_json::Value)) {
    let bytes = std::fs::read(good).unwrap();
    // Big chunks and no message indexes (16 bytes per message, uncompressed): the smallest
    // file the writer makes of these messages.
    let opts = mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd)).chunk_size(Some(24 << 20)).emit_message_indexes(false);
    let mut w = opts.create(std::io::BufWriter::new(std::fs::File::create(to).unwrap())).unwrap();
    for rec in mcap::read::LinearReader::new(&bytes).unwrap() {
        if let mcap::records::Record::Attachment { header, data, .. } = rec.unwrap() {
            let a = mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name.clone(),
                media_type: header.media_type.clone(),
                data,
            };
            w.attach(&a).unwrap();
        }
    }
    let mut done = false;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let mut data = m.data.to_vec();
        if m.channel.topic == "/bge/episode" {
            let mut v: serde_json::Value = serde_json::from_slice(&data).unwrap();
            edit_header(&mut v);
            data = serde_json::to_vec(&v).unwrap();
        }
        let copies = if m.channel.topic == topic && !std::mem::replace(&mut done, true) { 1 + extra } else { 1 };
        for i in 0..copies {
            if copies > 1 && topic == "/bge/episode" {
                // Each copy numbered as the next episode, so that the reader keeps it.
                let mut v: serde_json::Value = serde_json::from_slice(&data).unwrap();
                v["episode"] = i.into();
                data = serde_json::to_vec(&v).unwrap();
            }
            w.write(&mcap::Message {
                channel: m.channel.clone(),
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: std::borrow::Cow::Borrowed(&data),
            })
            .unwrap();
        }
    }
    w.finish().unwrap();
}

#[test]
fn a_small_file_cannot_make_a_reader_hold_more_than_its_bound() {
    // Issue 34: no input under 1 MB makes a command use more than 512 MB. Every message is
    // within its schema's size here; there are only too many of them: 150,000 copies of
    // one observation frame (1 GB decoded) under a header that allows a million steps,
    // and 300,000 copies of a header numbered 0, 1, 2… (about 600 MB).
    let dir = crate::scratch("harden-bomb");
    let good = two_short_episodes(&dir);
    let frames = dir.join("frames.mcap");
    bomb(&good, &frames, "/bge/obs", 150_000, |v| v["config"]["max_timesteps"] = 1_000_000.into());
    let headers = dir.join("headers.mcap");
    bomb(&good, &headers, "/bge/episode", 300_000, |_| {});
    for f in [&frames, &headers] {
        let len = std::fs::metadata(f).unwrap().len();
        assert!(len < 1 << 20, "{}: {len} bytes", f.display());
        for args in [vec!["verify", s(f)], vec!["render", s(f), "--out", s(&dir.join("b.gif"))], vec!["replay", s(f)]] {
            let (o, peak) = bge_peak_rss(&args);
            let (out, err) = texts(&o);
            assert_eq!(o.status.code(), Some(1), "{args:?}: {out}{err}");
            assert!(peak < 512 << 20, "{args:?}: peak resident memory {} MB", peak >> 20);
            if args[0] != "replay" || err.contains("decompression bomb") {
                assert!(err.contains(s(f)) && err.contains("decompression bomb"), "{args:?}: {err}");
            }
        }
    }
    // A Python reader of the same files (bge.Recording) is the same reader.
    assert!(bge::record::read::IndexedRecording::open(&frames).is_ok(), "the headers alone are small");
    let ix = bge::record::read::IndexedRecording::open(&frames).unwrap();
    assert!(ix.load(0).unwrap_err().to_string().contains("decompression bomb"));
}

#[test]
fn a_recording_bge_writes_decodes_to_well_under_the_readers_bound() {
    // The bound's margin, measured on the most repetitive recording there is: exp2's one
    // fixed layout, the expert's same 48-step episode every time, and exp3's random
    // layouts. The reader counts a state's JSON twice, so its estimate is at most twice
    // the chunks' decoded size.
    let dir = crate::scratch("harden-ratio");
    for (level, policy) in [("levels/exp2.ron", "expert"), ("levels/exp3.ron", "random")] {
        let path = dir.join("r.mcap");
        let o = bge(&["eval", level, "--policy", policy, "--episodes", "40", "--no-baseline", "--record", s(&path)]);
        assert!(o.status.success(), "{}", texts(&o).1);
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let decoded: u64 = summary.chunk_indexes.iter().map(|c| c.uncompressed_size).sum();
        let ratio = decoded as f64 / bytes.len() as f64;
        eprintln!("{level} {policy}: {} bytes decode to {decoded} ({ratio:.1}×)", bytes.len());
        // The reader's count is at most twice the decoded bytes; a margin of 3× beyond.
        assert!(
            2.0 * ratio * 3.0 < bge::limits::MAX_DECODED_RATIO as f64,
            "{level}: {ratio:.1}× leaves too little margin under {}×",
            bge::limits::MAX_DECODED_RATIO
        );
        Recording::open(&path).unwrap();
    }
}
