//! The window tools in a real window: Xvfb, with Mesa's software Vulkan (lavapipe). Each
//! test runs `bge replay|edit|play --script`, which feeds mouse and keyboard events through
//! Bevy's input messages and saves screenshots, then checks the screenshots' pixels and
//! the files the tool wrote. Built with the `window` feature only; needs `xvfb-run`
//! (`.ci/run` installs it).

use crate::{repo, scratch};
use bge::record::read::Recording;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs bge under a fresh X server.
fn run_x(dir: &Path, args: &[&str]) -> std::process::Output {
    let xdg = dir.join("xdg");
    std::fs::create_dir_all(&xdg).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700)).unwrap();
    }
    Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1400x900x24", env!("CARGO_BIN_EXE_bge")])
        .args(args)
        .current_dir(repo(""))
        .env("XDG_RUNTIME_DIR", &xdg)
        .output()
        .expect("xvfb-run is needed for the window tests (apt install xvfb xauth mesa-vulkan-drivers)")
}

/// Runs bge under a fresh X server; panics with its output when it fails.
fn bge_x(dir: &Path, args: &[&str]) -> String {
    let out = run_x(dir, args);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "bge {args:?} failed ({}):\n{text}", out.status);
    text
}

struct Shot {
    w: usize,
    h: usize,
    px: Vec<[u8; 3]>,
}

impl Shot {
    fn load(path: &Path) -> Shot {
        let (w, h, rgb) = crate::load_png(path).unwrap_or_else(|e| panic!("{e}"));
        let px = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        Shot { w, h, px }
    }

    fn at(&self, x: usize, y: usize) -> [u8; 3] {
        self.px[y * self.w + x]
    }

    /// The table's white background: its bounding box in pixels. Columns holding a long
    /// run of white (panel text never does) are grouped into contiguous runs, and the
    /// widest is the table (the agent's observation in a side panel is the other one);
    /// rows are then counted inside those columns.
    fn table_box(&self) -> (f32, f32, f32, f32) {
        let white = |c: [u8; 3]| c.iter().all(|&v| v >= 250);
        let runs = self.white_column_runs();
        let &(x0, x1) = runs.iter().max_by_key(|r| r.1 - r.0).expect("no white table in the screenshot");
        let rows: Vec<usize> = (0..self.h).filter(|&y| (x0..=x1).filter(|&x| white(self.at(x, y))).count() > 150).collect();
        assert!(!rows.is_empty(), "no white table in the screenshot");
        (x0 as f32, x1 as f32 + 1.0, rows[0] as f32, *rows.last().unwrap() as f32 + 1.0)
    }

    /// Runs of adjacent columns that hold a long run of white (more than 150 pixels):
    /// the table, and the agent's observation where a side panel shows it.
    fn white_column_runs(&self) -> Vec<(usize, usize)> {
        let white = |c: [u8; 3]| c.iter().all(|&v| v >= 250);
        let cols: Vec<usize> = (0..self.w).filter(|&x| (0..self.h).filter(|&y| white(self.at(x, y))).count() > 150).collect();
        let mut runs: Vec<(usize, usize)> = Vec::new();
        for &x in &cols {
            match runs.last_mut() {
                Some(r) if r.1 + 1 == x => r.1 = x,
                _ => runs.push((x, x)),
            }
        }
        runs
    }

    /// Centroid and count of the pixels of one colour (± 3 per channel) inside a box.
    fn centroid(&self, c: [u8; 3], b: (f32, f32, f32, f32)) -> Option<([f32; 2], usize)> {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for y in b.2 as usize..(b.3 as usize).min(self.h) {
            for x in b.0 as usize..(b.1 as usize).min(self.w) {
                let p = self.at(x, y);
                if p.iter().zip(c).all(|(&a, b)| a.abs_diff(b) <= 3) {
                    sx += x as f32;
                    sy += y as f32;
                    n += 1;
                }
            }
        }
        (n > 0).then(|| ([sx / n as f32 + 0.5, sy / n as f32 + 0.5], n))
    }
}

/// The fixed view's world → pixel map, from the table's white box (world [4, 796]² inside
/// the 4 px border line).
fn world_to_px(b: (f32, f32, f32, f32)) -> impl Fn([f32; 2]) -> [f32; 2] {
    let s = (b.1 - b.0) / 792.0;
    let (x0, y0) = (b.0 - 4.0 * s, b.2 - 4.0 * s);
    move |p: [f32; 2]| [x0 + p[0] * s, y0 + (800.0 - p[1]) * s]
}

fn near(a: [f32; 2], b: [f32; 2], tol: f32) -> bool {
    (a[0] - b[0]).hypot(a[1] - b[1]) <= tol
}

fn script(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn replay_opens_a_recording_seeks_and_shows_the_scene() {
    let dir = scratch("window-replay");
    let rec = dir.join("rec.mcap");
    let o = Command::new(env!("CARGO_BIN_EXE_bge"))
        .args(["eval", "levels/exp3.ron", "--episodes", "3", "--no-baseline", "--record", rec.to_str().unwrap()])
        .current_dir(repo(""))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let recording = Recording::open(&rec).unwrap();
    // Episode 2 at a step where the gripper is clear of the goal; reached with the keys:
    // open at step 0, End, then back with Left until the step.
    let ep = &recording.episodes[2];
    let k = (1..ep.states.len()).find(|&k| ep.steps[k].record.d_gg > 90.0).expect("a step with the gripper away from the goal");
    let back = ep.states.len() - 1 - k;
    let mut s = String::from("wait 15\nkey ArrowDown\nwait 2\nkey ArrowDown\nwait 2\nkey End\nwait 2\n");
    for _ in 0..back / 10 {
        s.push_str("key ShiftLeft ArrowLeft\nwait 1\n");
    }
    for _ in 0..back % 10 {
        s.push_str("key ArrowLeft\nwait 1\n");
    }
    let shot = dir.join("replay.png");
    s.push_str(&format!("wait 5\nscreenshot {}\nexit\n", shot.display()));
    let sc = script(&dir, "replay.txt", &s);
    bge_x(&dir, &["replay", rec.to_str().unwrap(), "--script", sc.to_str().unwrap()]);

    let img = Shot::load(&shot);
    let b = img.table_box();
    let map = world_to_px(b);
    assert!((b.1 - b.0 - (b.3 - b.2)).abs() <= 2.0, "the table is square: {b:?}");
    let scene = ep.scene(k).unwrap();
    let tol = 4.0;
    let (goal, n) = img.centroid([0, 200, 0], b).expect("the goal's green is on screen");
    assert!(
        near(goal, map([scene.goal.pose[0], scene.goal.pose[1]]), tol),
        "goal at {goal:?}, expected {:?} ({n} px)",
        map([scene.goal.pose[0], scene.goal.pose[1]])
    );
    let (target, _) = img.centroid([255, 255, 0], b).expect("the target's yellow is on screen");
    assert!(near(target, map(scene.target), tol + 2.0), "target at {target:?}, expected {:?}", map(scene.target));
    // The U's centroid sits 12.5 px behind the mouth's centre, along the heading.
    let [gx, gy, ga] = scene.gripper;
    let want = map([gx - 12.5 * ga.cos(), gy - 12.5 * ga.sin()]);
    let (gripper, _) = img.centroid([255, 0, 0], b).expect("the gripper's red is on screen");
    assert!(near(gripper, want, tol), "gripper at {gripper:?}, expected {want:?}");
}

fn layout(path: &Path) -> bge::level::Layout {
    bge::level::Level::load(path).unwrap_or_else(|e| panic!("{e}")).layout.expect("a layout")
}

#[test]
fn editor_moves_adds_undoes_and_saves_through_its_input_path() {
    let dir = scratch("window-edit");
    let level = dir.join("edited.ron");
    std::fs::copy(repo("levels/exp1.ron"), &level).unwrap();
    let before = bge::editor::Editor::open(&level).unwrap().level().layout.clone().unwrap();
    let (gx, gy) = (before.goal.x, before.goal.y);
    let shot = dir.join("edit.png");
    let s = format!(
        "wait 15
cursor-world {gx} {gy}
wait 2
press left
wait 2
cursor-world 450 300
wait 2
cursor-world 403 247
hold ShiftLeft
wait 2
release left
wait 2
up ShiftLeft
wait 3
key KeyA
wait 3
key ControlLeft KeyZ
wait 3
key ControlLeft KeyS
wait 5
screenshot {}
key F5
wait 5
key ArrowUp
wait 3
key ArrowUp
wait 3
screenshot {}
key Escape
wait 3
quit
wait 30
exit
",
        shot.display(),
        dir.join("test-run.png").display()
    );
    let sc = script(&dir, "edit.txt", &s);
    bge_x(&dir, &["edit", level.to_str().unwrap(), "--script", sc.to_str().unwrap()]);

    let after = layout(&level);
    assert_eq!((after.goal.x, after.goal.y), (400.0, 250.0), "the drag moved the goal, snapped to the 10 px grid (Shift)");
    assert_eq!(after.clutter.len(), before.clutter.len(), "the added clutter item was undone");
    assert_eq!(after.gripper, before.gripper);
    assert_eq!(after.target, before.target);
    let o = Command::new(env!("CARGO_BIN_EXE_bge")).args(["level", "check", level.to_str().unwrap()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let img = Shot::load(&shot);
    let b = img.table_box();
    // The side panel shows the agent's view (an egui texture): its white table is there too.
    assert!(
        img.white_column_runs().iter().any(|r| r.0 as f32 > b.1 && r.1 - r.0 > 40),
        "the agent's view is drawn in the side panel: white column runs {:?}, table {b:?}",
        img.white_column_runs()
    );
    let (goal, _) = img.centroid([0, 200, 0], b).expect("the goal's green is on screen");
    assert!(near(goal, world_to_px(b)([400.0, 250.0]), 4.0), "the goal is drawn where it was dropped: {goal:?}");
    // A test run (F5, two steps forward, Esc) drove the gripper and left the level alone.
    let run = Shot::load(&dir.join("test-run.png"));
    let rb = run.table_box();
    let (g, _) = run.centroid([255, 0, 0], rb).expect("the gripper during the test run");
    let at_rest = world_to_px(rb)([before.gripper.x - 12.5 * before.gripper.angle.cos(), before.gripper.y - 12.5 * before.gripper.angle.sin()]);
    assert!(!near(g, at_rest, 4.0), "the test run moved the gripper: {g:?}");
    assert_eq!(layout(&level), after, "the test run left the layout unchanged");
}

#[test]
fn editor_asks_before_quitting_with_unsaved_changes() {
    let dir = scratch("window-edit-quit");
    let level = dir.join("kept.ron");
    std::fs::copy(repo("tests/levels/push_straight.ron"), &level).unwrap();
    let original = std::fs::read(&level).unwrap();
    let l = layout(&level);
    let shot = dir.join("asked.png");
    let s = format!(
        "wait 15\ncursor-world {} {}\nwait 2\npress left\nwait 2\ncursor-world 300 650\nwait 2\nrelease left\nwait 3\nquit\nwait 10\nscreenshot {}\nexit\n",
        l.target.x,
        l.target.y,
        shot.display()
    );
    let sc = script(&dir, "quit.txt", &s);
    bge_x(&dir, &["edit", level.to_str().unwrap(), "--script", sc.to_str().unwrap()]);
    assert!(shot.exists(), "the editor was still open after the quit request (it asks first)");
    assert_eq!(std::fs::read(&level).unwrap(), original, "nothing was written without a save");
}

#[test]
fn editor_test_run_records_the_keyboard_steps_to_mcap() {
    let dir = scratch("window-edit-record");
    let mcap = dir.join("test-run.mcap");
    // F5 starts the test run (keyboard driver), five single key presses step it, Esc
    // stops it and closes the recording.
    let mut s = String::from("wait 10\nkey F5\nwait 5\n");
    for k in ["ArrowUp", "ArrowUp", "ArrowLeft", "ArrowUp", "ArrowRight"] {
        s += &format!("key {k}\nwait 3\n");
    }
    s += "key Escape\nwait 3\nexit\n";
    let sc = script(&dir, "record.txt", &s);
    let out = bge_x(&dir, &["edit", "levels/exp1.ron", "--script", sc.to_str().unwrap(), "--record", mcap.to_str().unwrap()]);
    let rec = Recording::open(&mcap).unwrap_or_else(|e| panic!("{e}\n{out}"));
    let ep = rec.episode(0).unwrap();
    assert_eq!(ep.header.policy, "keyboard", "{out}");
    let actions: Vec<_> = ep.steps[1..].iter().map(|s| s.record.action).collect();
    assert_eq!(actions, [0, 0, 2, 0, 3].map(Some), "the keys' actions, in order\n{out}");
    let v = Command::new(env!("CARGO_BIN_EXE_bge")).args(["verify", mcap.to_str().unwrap()]).current_dir(repo("")).output().unwrap();
    let text = String::from_utf8_lossy(&v.stdout).into_owned() + &String::from_utf8_lossy(&v.stderr);
    assert!(v.status.success() && text.contains("identical"), "{text}");
}

#[test]
fn play_shows_a_policy_acting_live() {
    let dir = scratch("window-play");
    let shot = dir.join("play.png");
    let sc = script(&dir, "play.txt", &format!("wait 40\nkey KeyV\nwait 5\nscreenshot {}\nexit\n", shot.display()));
    let mcap = dir.join("play.mcap");
    let out = bge_x(
        &dir,
        &["play", "levels/exp3.ron", "--policy", "tests/fixtures/ppo_gray.onnx", "--script", sc.to_str().unwrap(), "--record", mcap.to_str().unwrap()],
    );
    let img = Shot::load(&shot);
    // The agent view (V): the gripper is on screen, drawn by the live environment.
    let all = (0.0, img.w as f32, 0.0, img.h as f32);
    let (_, red) = img.centroid([255, 0, 0], all).unwrap_or_else(|| panic!("no gripper on screen\n{out}"));
    assert!(red > 200, "the gripper is drawn ({red} px)");
    // The policy acted: the recording holds its steps, each with an action, and they
    // re-simulate bit for bit.
    let rec = Recording::open(&mcap).unwrap();
    let ep = rec.episode(0).unwrap();
    assert_eq!(ep.header.policy, "tests/fixtures/ppo_gray.onnx", "{out}");
    assert!(ep.steps.len() > 3 && ep.steps[1..].iter().all(|s| s.record.action.is_some()), "{} steps\n{out}", ep.steps.len());
    let v = Command::new(env!("CARGO_BIN_EXE_bge")).args(["verify", mcap.to_str().unwrap()]).current_dir(repo("")).output().unwrap();
    let text = String::from_utf8_lossy(&v.stdout).into_owned() + &String::from_utf8_lossy(&v.stderr);
    assert!(v.status.success() && text.contains("identical"), "{text}");
}

#[test]
fn window_tools_refuse_bad_input_before_opening_a_window() {
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_bge"))
            .args(args)
            .current_dir(repo(""))
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .env_remove("WAYLAND_SOCKET")
            .output()
            .unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (code, err) = run(&["play", "levels/exp3.ron", "--policy", "tests/fixtures/ppo_rgb.onnx"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("ppo_rgb.onnx") && err.contains("12 input channels"), "{err}");
    let (code, err) = run(&["replay", "Cargo.toml"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("Cargo.toml: not an MCAP file"), "{err}");
    let (code, err) = run(&["edit", "levels/exp1.ron"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("no display") && err.contains("xvfb-run"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn editor_config_fields_apply_valid_values_and_refuse_bad_ones() {
    let dir = scratch("window-edit-config");
    let level = dir.join("config.ron");
    std::fs::copy(repo("levels/exp1.ron"), &level).unwrap();
    let shot = dir.join("config.png");
    // The fields of the config panel, found by name where the editor drew them this frame
    // (`cursor-widget`): max_timesteps, then agent_speed.
    let field = |key: &str| format!("cursor-widget config.{key}\nwait 2\npress left\nwait 1\nrelease left\nwait 3\nkey ControlLeft KeyA\nwait 2\n");
    let s = format!(
        "wait 15\n{}type 123\nwait 2\nkey Enter\nwait 5\n{}type -5\nwait 2\nkey Enter\nwait 5\nscreenshot {}\nkey ControlLeft KeyS\nwait 5\nexit\n",
        field("max_timesteps"),
        field("agent_speed"),
        shot.display()
    );
    let sc = script(&dir, "config.txt", &s);
    bge_x(&dir, &["edit", level.to_str().unwrap(), "--script", sc.to_str().unwrap()]);
    let saved = bge::level::Level::load(&level).unwrap();
    assert_eq!(saved.config.max_timesteps, 123, "typed into its field, applied on Enter, saved");
    assert_eq!(saved.config.agent_speed, 300.0, "-5 was refused (the field shows why)");
    // The refused value is shown in red next to its field.
    let img = Shot::load(&shot);
    let red = img.centroid([255, 128, 128], (0.0, 400.0, 260.0, 330.0));
    assert!(red.is_some_and(|(_, n)| n > 20), "the refused value and its message are drawn in red");
    // A widget the editor did not draw ends the run with an error naming it.
    let sc = script(&dir, "nowidget.txt", "wait 10\ncursor-widget config.nope\nwait 5\nexit\n");
    let o = run_x(&dir, &["edit", level.to_str().unwrap(), "--script", sc.to_str().unwrap()]);
    assert!(!o.status.success(), "an unknown widget must fail the run");
    assert!(String::from_utf8_lossy(&o.stderr).contains("no widget named `config.nope`"), "{}", String::from_utf8_lossy(&o.stderr));
}
