//! `bge edit [LEVEL]`: the level editor's window, a front end to [`crate::editor::Editor`]
//! (every change goes through its commands, so undo/redo, validation and atomic saves are
//! the tested headless logic).
//!
//! Mouse: click a body to select it, drag to move it; drag the round handle to rotate,
//! the square corner handle to resize clutter. Hold Shift to snap (10 px grid, 15°).
//! Keys: Ctrl+Z undo · Ctrl+Y or Ctrl+Shift+Z redo · Ctrl+S save · Ctrl+Shift+S save as ·
//! A add clutter at the pointer · Ctrl+D duplicate · Delete remove clutter · Esc deselect
//! (or stop a test run) · F5 test run · Ctrl+Q quit (unsaved changes are asked about).
//! A test run is recorded to MCAP when the panel's "record to" box is ticked (or with
//! `bge edit --record FILE.mcap`); stopping the run closes the file.

mod panels;

use super::live::Live;
use super::script::{QuitRequested, Script, Widgets};
use super::table::{TableScene, WorldCamera, scene_of_layout};
use super::{UiFocus, UiPass, base_app, run_app, show_frame};
use crate::cli::window::EditArgs;
use crate::config::{Kind, PARAMS, Param, Value};
use crate::editor::{Edit, Editor, Target, Warning, snap, snap_angle};
use crate::env::Env;
use crate::level::{ClutterItem, Layout, Level};
use crate::policy::{PolicySpec, Selection};
use crate::sim::{GOAL_HALF, TARGET_RADIUS};
use bevy::prelude::*;
use bevy::window::PrimaryWindow;
use bevy_egui::{EguiPrimaryContextPass, egui};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Mutex;

const GRID: f32 = 10.0;
const ANGLE_STEP: f32 = 15.0;
const HANDLE: f32 = 9.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum DragKind {
    Move,
    Rotate,
    Resize,
}

#[derive(Debug, Clone, Copy)]
struct Drag {
    target: Target,
    kind: DragKind,
    /// Pointer minus the body's centre when the drag began (moves keep it).
    grab: Vec2,
    /// The pointer now, world px.
    at: Vec2,
    moved: bool,
}

/// What the test run is driven by.
#[derive(Debug, Clone, PartialEq)]
enum Driver {
    Keyboard,
    Random,
    Expert,
    Onnx(String),
}

/// The editor window's state.
#[derive(Resource)]
pub struct EditState {
    ed: Editor,
    selected: Option<Target>,
    drag: Option<Drag>,
    cursor: Option<Vec2>,
    preview_seed: u64,
    fields: ConfigFields,
    status: Option<(bool, String)>,
    save_as: Option<String>,
    quit_dialog: bool,
    test: TestRun,
    obs: Obs,
    /// Shift is held: snap to the grid and angle steps.
    snapping: bool,
}

/// The config rows' editing state.
#[derive(Default)]
struct ConfigFields {
    /// Text being typed into a field, by key.
    texts: BTreeMap<&'static str, String>,
    /// The message for a refused value, by key.
    errors: BTreeMap<&'static str, String>,
}

/// The test run: who drives it, where it is recorded, and the run itself while it lasts.
struct TestRun {
    driver: Driver,
    /// Record test runs to this file (None: off).
    record: Option<String>,
    live: Option<Mutex<Live>>,
}

/// The agent's view of the level as shown, from an environment reset on it.
#[derive(Default)]
struct Obs {
    /// The preview's environment, made once and given each edited level in place
    /// ([`Env::set_level`]): no new app per drag frame.
    env: Option<Env>,
    level: Option<Level>,
    seed: u64,
    frame: Option<(Vec<u8>, usize)>,
    scene: Option<crate::observe::Scene>,
    error: Option<String>,
    tex: Option<egui::TextureHandle>,
}

impl EditState {
    fn live(&mut self) -> Option<&mut Live> {
        self.test.live.as_mut().map(|m| m.get_mut().unwrap_or_else(|e| e.into_inner()))
    }

    fn apply(&mut self, e: Edit) {
        match self.ed.apply(e) {
            Ok(()) => self.status = None,
            Err(err) => self.status = Some((false, err.to_string())),
        }
        if let Some(Target::Clutter(i)) = self.selected
            && self.ed.level().layout.as_ref().is_none_or(|l| i >= l.clutter.len())
        {
            self.selected = None;
        }
    }

    /// The layout as shown: the level's, with the drag in progress applied.
    fn shown_layout(&self) -> Option<Layout> {
        let mut l = self.ed.level().layout.clone()?;
        if let Some(d) = self.drag.filter(|d| d.moved) {
            let (x, y, a, w, h) = self.drag_result(&d);
            match d.target {
                Target::Gripper => (l.gripper.x, l.gripper.y, l.gripper.angle) = (x, y, a),
                Target::Goal => (l.goal.x, l.goal.y, l.goal.angle) = (x, y, a),
                Target::Target => (l.target.x, l.target.y) = (x, y),
                Target::Clutter(i) => {
                    if let Some(c) = l.clutter.get_mut(i) {
                        (c.x, c.y, c.angle, c.w, c.h) = (x, y, a, w, h);
                    }
                }
            }
        }
        Some(l)
    }

    /// The pose and size a drag gives its body: (x, y, angle, w, h).
    fn drag_result(&self, d: &Drag) -> (f32, f32, f32, f32, f32) {
        let snapping = self.snapping;
        let Some((c, a, w, h)) = body(self.ed.level(), d.target) else { return (0.0, 0.0, 0.0, 0.0, 0.0) };
        match d.kind {
            DragKind::Move => {
                let p = d.at - d.grab;
                let (x, y) = if snapping { (snap(p.x, GRID), snap(p.y, GRID)) } else { (p.x, p.y) };
                (x, y, a, w, h)
            }
            DragKind::Rotate => {
                let v = d.at - c;
                let mut na = v.y.atan2(v.x);
                if snapping {
                    na = snap_angle(na, ANGLE_STEP);
                }
                (c.x, c.y, na, w, h)
            }
            DragKind::Resize => {
                let local = Vec2::from_angle(-a).rotate(d.at - c);
                let (mut nw, mut nh) = ((2.0 * local.x.abs()).clamp(1.0, 400.0), (2.0 * local.y.abs()).clamp(1.0, 400.0));
                if snapping {
                    nw = snap(nw, GRID).max(GRID);
                    nh = snap(nh, GRID).max(GRID);
                }
                (c.x, c.y, a, nw, nh)
            }
        }
    }
}

/// A body's centre, angle and size in a level's layout.
fn body(level: &Level, t: Target) -> Option<(Vec2, f32, f32, f32)> {
    let l = level.layout.as_ref()?;
    Some(match t {
        Target::Gripper => (Vec2::new(l.gripper.x, l.gripper.y), l.gripper.angle, 50.0, 80.0),
        Target::Goal => (Vec2::new(l.goal.x, l.goal.y), l.goal.angle, 2.0 * GOAL_HALF, 2.0 * GOAL_HALF),
        Target::Target => (Vec2::new(l.target.x, l.target.y), 0.0, 2.0 * TARGET_RADIUS, 2.0 * TARGET_RADIUS),
        Target::Clutter(i) => {
            let c = l.clutter.get(i)?;
            (Vec2::new(c.x, c.y), c.angle, c.w, c.h)
        }
    })
}

/// The rotate handle's position (bodies with an angle).
fn rotate_handle(level: &Level, t: Target) -> Option<Vec2> {
    if t == Target::Target {
        return None;
    }
    let (c, a, w, _) = body(level, t)?;
    let reach = match t {
        Target::Gripper => 45.0,
        _ => w / 2.0 + 25.0,
    };
    Some(c + Vec2::from_angle(a) * reach)
}

/// The resize handle's position (clutter only): the (+w/2, +h/2) corner.
fn resize_handle(level: &Level, t: Target) -> Option<Vec2> {
    let Target::Clutter(_) = t else { return None };
    let (c, a, w, h) = body(level, t)?;
    Some(c + Vec2::from_angle(a).rotate(Vec2::new(w / 2.0, h / 2.0)))
}

/// The body under a world point: the gripper, the goal, clutter (topmost first), then the
/// target, as they are drawn.
fn pick(level: &Level, p: Vec2) -> Option<Target> {
    let l = level.layout.as_ref()?;
    let inside = |t: Target, x0: f32, x1: f32, y0: f32, y1: f32| -> bool {
        let Some((c, a, _, _)) = body(level, t) else { return false };
        let q = Vec2::from_angle(-a).rotate(p - c);
        (x0..=x1).contains(&q.x) && (y0..=y1).contains(&q.y)
    };
    if inside(Target::Gripper, -30.0, 20.0, -40.0, 40.0) {
        return Some(Target::Gripper);
    }
    if inside(Target::Goal, -GOAL_HALF, GOAL_HALF, -GOAL_HALF, GOAL_HALF) {
        return Some(Target::Goal);
    }
    for (i, c) in l.clutter.iter().enumerate().rev() {
        if inside(Target::Clutter(i), -c.w / 2.0, c.w / 2.0, -c.h / 2.0, c.h / 2.0) {
            return Some(Target::Clutter(i));
        }
    }
    (p.distance(Vec2::new(l.target.x, l.target.y)) <= TARGET_RADIUS).then_some(Target::Target)
}

/// Opens the editor window.
pub fn run(a: EditArgs) -> anyhow::Result<ExitCode> {
    let ed = match &a.level {
        Some(p) => Editor::open(p)?,
        None => Editor::new_from(&a.template)?,
    };
    let script = a.script.as_deref().map(Script::load).transpose()?;
    super::check_display()?;
    let title = format!("bge edit — {}", a.level.as_ref().map_or("untitled".into(), |p| p.display().to_string()));
    let mut app = base_app(&title, script);
    app.insert_resource(EditState {
        ed,
        selected: None,
        drag: None,
        cursor: None,
        preview_seed: 0,
        fields: ConfigFields::default(),
        status: None,
        save_as: None,
        quit_dialog: false,
        test: TestRun { driver: Driver::Keyboard, record: a.record.as_ref().map(|p| p.display().to_string()), live: None },
        obs: Obs::default(),
        snapping: false,
    });
    app.add_systems(Update, (pointer, shortcuts, advance_test, show, quit).chain());
    app.add_systems(Update, overlay);
    app.add_systems(EguiPrimaryContextPass, panels::ui);
    Ok(run_app(app))
}

fn world_cursor(window: &Window, camera: &Query<(&Camera, &GlobalTransform), With<WorldCamera>>) -> Option<Vec2> {
    let (cam, gt) = camera.single().ok()?;
    let p = window.cursor_position()?;
    let vp = cam.logical_viewport_rect()?;
    if !vp.contains(p) {
        return None;
    }
    cam.viewport_to_world_2d(gt, p).ok()
}

/// Mouse: select, drag to move, rotate and resize through the handles.
fn pointer(
    mut st: ResMut<EditState>,
    buttons: Res<ButtonInput<MouseButton>>,
    keys: Res<ButtonInput<KeyCode>>,
    focus: Res<UiFocus>,
    window: Query<&Window, With<PrimaryWindow>>,
    camera: Query<(&Camera, &GlobalTransform), With<WorldCamera>>,
) {
    let Ok(win) = window.single() else { return };
    let st = &mut *st;
    st.cursor = world_cursor(win, &camera);
    st.snapping = keys.any_pressed([KeyCode::ShiftLeft, KeyCode::ShiftRight]);
    if st.test.live.is_some() || st.save_as.is_some() || st.quit_dialog {
        st.drag = None;
        return;
    }
    if let (Some(mut d), Some(p)) = (st.drag, st.cursor)
        && p.distance(d.at) > 0.0
    {
        d.moved = true;
        d.at = p;
        st.drag = Some(d);
    }
    if buttons.just_pressed(MouseButton::Left) && !focus.pointer {
        let Some(p) = st.cursor else { return };
        let level = st.ed.level();
        let on_handle = |h: Option<Vec2>| h.is_some_and(|h| h.distance(p) <= HANDLE + 3.0);
        let grabbed = match st.selected {
            Some(t) if on_handle(rotate_handle(level, t)) => Some((t, DragKind::Rotate)),
            Some(t) if on_handle(resize_handle(level, t)) => Some((t, DragKind::Resize)),
            _ => pick(level, p).map(|t| (t, DragKind::Move)),
        };
        match grabbed {
            Some((t, kind)) => {
                let c = body(level, t).map_or(p, |b| b.0);
                st.selected = Some(t);
                st.drag = Some(Drag { target: t, kind, grab: p - c, at: p, moved: false });
            }
            None => {
                st.selected = None;
                if level.layout.is_none() {
                    st.status = Some((false, "the level is randomised: turn randomise off to place bodies".into()));
                }
            }
        }
    }
    if buttons.just_released(MouseButton::Left)
        && let Some(d) = st.drag.take()
        && d.moved
    {
        let (x, y, a, w, h) = st.drag_result(&d);
        let edit = match (d.kind, d.target) {
            (DragKind::Move, t) => Edit::Move(t, x, y),
            (DragKind::Rotate, t) => Edit::Rotate(t, a),
            (DragKind::Resize, Target::Clutter(i)) => Edit::Resize(i, w, h),
            (DragKind::Resize, _) => return,
        };
        st.apply(edit);
    }
}

/// Keyboard shortcuts (not while a text field has the keyboard, or during a test run).
fn shortcuts(mut st: ResMut<EditState>, keys: Res<ButtonInput<KeyCode>>, focus: Res<UiFocus>, mut quit: ResMut<QuitRequested>) {
    let st = &mut *st;
    if st.test.live.is_some() {
        if keys.just_pressed(KeyCode::Escape) {
            stop_test(st);
        }
        return;
    }
    if focus.keyboard || st.save_as.is_some() || st.quit_dialog {
        return;
    }
    let ctrl = keys.any_pressed([KeyCode::ControlLeft, KeyCode::ControlRight]);
    let shift = keys.any_pressed([KeyCode::ShiftLeft, KeyCode::ShiftRight]);
    if ctrl && keys.just_pressed(KeyCode::KeyZ) {
        if shift {
            st.ed.redo()
        } else {
            st.ed.undo()
        };
    } else if ctrl && keys.just_pressed(KeyCode::KeyY) {
        st.ed.redo();
    } else if ctrl && keys.just_pressed(KeyCode::KeyS) {
        if shift || st.ed.path().is_none() {
            st.save_as = Some(st.ed.path().map_or("levels/untitled.ron".into(), |p| p.display().to_string()));
        } else {
            save(st, None);
        }
    } else if ctrl && keys.just_pressed(KeyCode::KeyQ) {
        quit.0 = true;
    } else if ctrl && keys.just_pressed(KeyCode::KeyD) {
        if let Some(Target::Clutter(i)) = st.selected {
            st.apply(Edit::DuplicateClutter(i));
            let n = st.ed.level().layout.as_ref().map_or(0, |l| l.clutter.len());
            st.selected = n.checked_sub(1).map(Target::Clutter);
        }
    } else if !ctrl && keys.just_pressed(KeyCode::KeyA) {
        let p = st.cursor.unwrap_or(Vec2::splat(crate::WORLD_SIZE / 2.0));
        let p = if st.snapping { Vec2::new(snap(p.x, GRID), snap(p.y, GRID)) } else { p };
        st.apply(Edit::AddClutter(ClutterItem { x: p.x, y: p.y, angle: 0.0, w: 40.0, h: 40.0, mass: None }));
        let n = st.ed.level().layout.as_ref().map_or(0, |l| l.clutter.len());
        st.selected = n.checked_sub(1).map(Target::Clutter);
    } else if keys.any_just_pressed([KeyCode::Delete, KeyCode::Backspace]) {
        if let Some(Target::Clutter(i)) = st.selected {
            st.apply(Edit::DeleteClutter(i));
            st.selected = None;
        }
    } else if keys.just_pressed(KeyCode::Escape) {
        st.selected = None;
        st.drag = None;
    } else if keys.just_pressed(KeyCode::F5) {
        start_test(st);
    }
    if st.selected.is_some_and(|t| body(st.ed.level(), t).is_none()) {
        st.selected = None;
    }
}

fn save(st: &mut EditState, to: Option<PathBuf>) {
    let r = match &to {
        Some(p) => st.ed.save_as(p),
        None => st.ed.save(),
    };
    st.status = Some(match r {
        Ok(()) => (true, format!("saved {}", st.ed.path().map_or(String::new(), |p| p.display().to_string()))),
        Err(e) => (false, format!("not saved: {e}")),
    });
}

fn start_test(st: &mut EditState) {
    let spec = match &st.test.driver {
        Driver::Keyboard => None,
        Driver::Random => Some(PolicySpec::Random),
        Driver::Expert => Some(PolicySpec::Expert),
        Driver::Onnx(p) => Some(PolicySpec::Onnx { path: PathBuf::from(p), selection: Selection::Greedy }),
    };
    let started = Live::new(st.ed.level().clone(), spec.as_ref(), st.preview_seed).and_then(|mut live| {
        if let Some(p) = &st.test.record {
            live.record_to(std::path::Path::new(p)).map_err(|e| e.context(format!("cannot record to {p}")))?;
        }
        Ok(live)
    });
    match started {
        Ok(live) => {
            st.test.live = Some(Mutex::new(live));
            st.selected = None;
            let rec = st.test.record.as_ref().map_or(String::new(), |p| format!(", recording to {p}"));
            st.status = Some((true, format!("test run{rec}: Esc returns to editing")));
        }
        Err(e) => st.status = Some((false, format!("cannot start the test run: {e:#}"))),
    }
}

/// Ends the test run; a recording is closed and its file reported.
fn stop_test(st: &mut EditState) {
    let Some(live) = st.test.live.take() else { return };
    let mut live = live.into_inner().unwrap_or_else(|e| e.into_inner());
    st.status = match live.finish_recording() {
        Some(Ok((path, n))) => Some((true, format!("recorded {n} episode(s) to {}", path.display()))),
        Some(Err(e)) => Some((false, format!("the recording failed: {e}"))),
        None => None,
    };
}

fn advance_test(time: Res<Time>, keys: Res<ButtonInput<KeyCode>>, focus: Res<UiFocus>, mut st: ResMut<EditState>) {
    if let Some(live) = st.live() {
        live.update(time.delta_secs(), &keys, focus.keyboard);
    }
}

/// The table shows the test run, or the layout as edited (or, for a randomised level,
/// what an episode with the preview seed starts from); the observation follows it.
fn show(mut st: ResMut<EditState>, mut table: ResMut<TableScene>) {
    let st = &mut *st;
    if let Some(live) = st.live() {
        table.scene = live.scene();
        return;
    }
    let mut shown = st.ed.level().clone();
    shown.layout = st.shown_layout();
    if st.obs.level.as_ref() != Some(&shown) || st.obs.seed != st.preview_seed {
        st.obs.seed = st.preview_seed;
        st.obs.frame = None;
        st.obs.scene = None;
        st.obs.error = None;
        let seed = st.preview_seed;
        let shown_env = match st.obs.env.take() {
            Some(mut env) => env.set_level(shown.clone()).map(|()| env),
            None => Env::new(shown.clone()),
        };
        match shown_env {
            Ok(mut env) => {
                match env.reset(Some(seed)) {
                    Ok(_) => {
                        st.obs.frame = Some((env.newest_frame(), env.config().frame_channels()));
                        st.obs.scene = env.scene();
                    }
                    Err(e) => st.obs.error = Some(e.to_string()),
                }
                st.obs.env = Some(env);
            }
            Err(e) => st.obs.error = Some(e.to_string()),
        }
        st.obs.level = Some(shown.clone());
    }
    table.scene = match &shown.layout {
        Some(l) => Some(scene_of_layout(l)),
        None => st.obs.scene.clone(),
    };
}

fn quit(mut st: ResMut<EditState>, mut req: ResMut<QuitRequested>, mut exit: MessageWriter<AppExit>) {
    if !req.0 {
        return;
    }
    req.0 = false;
    if st.ed.is_dirty() {
        st.quit_dialog = true;
    } else {
        exit.write(AppExit::Success);
    }
}

/// Selection, handles and warnings, drawn over the table.
fn overlay(st: Res<EditState>, mut gizmos: Gizmos) {
    if st.test.live.is_some() {
        return;
    }
    let mut level = st.ed.level().clone();
    level.layout = st.shown_layout();
    let outline = |g: &mut Gizmos, t: Target, colour: Color, grow: f32| {
        let Some((c, a, w, h)) = body(&level, t) else { return };
        if t == Target::Target {
            g.circle_2d(Isometry2d::from_translation(c), w / 2.0 + grow, colour);
        } else {
            let centre = if t == Target::Gripper { c + Vec2::from_angle(a) * -5.0 } else { c };
            g.rect_2d(Isometry2d::new(centre, Rot2::radians(a)), Vec2::new(w + 2.0 * grow, h + 2.0 * grow), colour);
        }
    };
    for w in crate::editor::warnings(&level) {
        match w {
            Warning::Overlap(a, b) => {
                for t in [a, b] {
                    outline(&mut gizmos, t, Color::srgb(1.0, 0.55, 0.0), 6.0);
                }
            }
            Warning::OutOfBounds(t) => outline(&mut gizmos, t, Color::srgb(1.0, 0.0, 0.3), 9.0),
        }
    }
    if let Some(t) = st.selected {
        let sel = Color::srgb(0.1, 0.8, 1.0);
        outline(&mut gizmos, t, sel, 3.0);
        if let (Some(h), Some((c, ..))) = (rotate_handle(&level, t), body(&level, t)) {
            gizmos.line_2d(c, h, sel);
            gizmos.circle_2d(Isometry2d::from_translation(h), HANDLE, sel);
        }
        if let (Some(h), Some((_, a, ..))) = (resize_handle(&level, t), body(&level, t)) {
            gizmos.rect_2d(Isometry2d::new(h, Rot2::radians(a)), Vec2::splat(2.0 * HANDLE), sel);
        }
    }
}
