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

use super::live::Live;
use super::script::{QuitRequested, Script};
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
    /// Text being typed into a config field, and the message for a refused value.
    texts: BTreeMap<&'static str, String>,
    errors: BTreeMap<&'static str, String>,
    status: Option<(bool, String)>,
    save_as: Option<String>,
    quit_dialog: bool,
    driver: Driver,
    /// Record test runs to this file (None: off).
    record: Option<String>,
    test: Option<Mutex<Live>>,
    obs: Obs,
    /// Shift is held: snap to the grid and angle steps.
    snapping: bool,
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
        self.test.as_mut().map(|m| m.get_mut().unwrap_or_else(|e| e.into_inner()))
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
        texts: BTreeMap::new(),
        errors: BTreeMap::new(),
        status: None,
        save_as: None,
        quit_dialog: false,
        driver: Driver::Keyboard,
        record: a.record.as_ref().map(|p| p.display().to_string()),
        test: None,
        obs: Obs::default(),
        snapping: false,
    });
    app.add_systems(Update, (pointer, shortcuts, advance_test, show, quit).chain());
    app.add_systems(Update, overlay);
    app.add_systems(EguiPrimaryContextPass, ui);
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
    if st.test.is_some() || st.save_as.is_some() || st.quit_dialog {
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
    if st.test.is_some() {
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
        if shift { st.ed.redo() } else { st.ed.undo() };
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
    let spec = match &st.driver {
        Driver::Keyboard => None,
        Driver::Random => Some(PolicySpec::Random),
        Driver::Expert => Some(PolicySpec::Expert),
        Driver::Onnx(p) => Some(PolicySpec::Onnx { path: PathBuf::from(p), selection: Selection::Greedy }),
    };
    let started = Live::new(st.ed.level().clone(), spec.as_ref(), st.preview_seed).and_then(|mut live| {
        if let Some(p) = &st.record {
            live.record_to(std::path::Path::new(p)).map_err(|e| e.context(format!("cannot record to {p}")))?;
        }
        Ok(live)
    });
    match started {
        Ok(live) => {
            st.test = Some(Mutex::new(live));
            st.selected = None;
            let rec = st.record.as_ref().map_or(String::new(), |p| format!(", recording to {p}"));
            st.status = Some((true, format!("test run{rec}: Esc returns to editing")));
        }
        Err(e) => st.status = Some((false, format!("cannot start the test run: {e:#}"))),
    }
}

/// Ends the test run; a recording is closed and its file reported.
fn stop_test(st: &mut EditState) {
    let Some(live) = st.test.take() else { return };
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
    if st.test.is_some() {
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
                for n in [a, b] {
                    if let Ok(t) = n.parse::<Target>() {
                        outline(&mut gizmos, t, Color::srgb(1.0, 0.55, 0.0), 6.0);
                    }
                }
            }
            Warning::OutOfBounds(n) => {
                if let Ok(t) = n.parse::<Target>() {
                    outline(&mut gizmos, t, Color::srgb(1.0, 0.0, 0.3), 9.0);
                }
            }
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

fn config_row(ui: &mut egui::Ui, st: &mut EditState, p: &'static Param, value: String) {
    let key = p.name;
    let range = p.kind.range();
    ui.label(key).on_hover_text(format!("{}\nrange: {range}", p.meaning()));
    let mut edit: Option<Value> = None;
    match p.kind {
        Kind::Bool => {
            let mut b = value == "true";
            if ui.checkbox(&mut b, "").changed() {
                edit = Some(Value::Bool(b));
            }
        }
        Kind::Choice(names) => {
            let mut v = value.clone();
            egui::ComboBox::from_id_salt(key).selected_text(&v).show_ui(ui, |ui| {
                for n in names {
                    ui.selectable_value(&mut v, n.to_string(), *n);
                }
            });
            if v != value {
                edit = Some(Value::Str(v));
            }
        }
        _ => {
            let text = st.texts.entry(key).or_insert_with(|| value.clone());
            let bad = st.errors.contains_key(key);
            let mut te = egui::TextEdit::singleline(text).desired_width(90.0).id_salt(key);
            if bad {
                te = te.text_color(egui::Color32::LIGHT_RED);
            }
            let r = ui.add(te);
            if r.lost_focus() && *text != value {
                edit = Some(Value::parse(text.trim()));
            } else if !r.has_focus() && !bad && *text != value {
                *text = value.clone(); // follow undo/redo
            }
        }
    }
    ui.label(egui::RichText::new(range).small().weak());
    ui.end_row();
    if let Some(v) = edit {
        match st.ed.apply(Edit::Set(key.to_string(), v)) {
            Ok(()) => {
                st.errors.remove(key);
                st.texts.remove(key);
            }
            Err(e) => {
                st.errors.insert(key, e.to_string());
            }
        }
    }
    if let Some(e) = st.errors.get(key) {
        ui.label("");
        // Wrapped to the field's column, so that a long message does not widen the panel.
        ui.scope(|ui| {
            ui.set_max_width(240.0);
            ui.add(egui::Label::new(egui::RichText::new(e).color(egui::Color32::LIGHT_RED)).wrap());
        });
        ui.label("");
        ui.end_row();
    }
}

fn ui(
    mut st: ResMut<EditState>,
    mut table: ResMut<TableScene>,
    mut exit: MessageWriter<AppExit>,
    mut pass: UiPass,
) -> Result {
    let (ctx, mut root) = pass.begin("edit")?;
    let st = &mut *st;

    let top = egui::Panel::top("file")
        .show(&mut root, |ui| {
            ui.horizontal(|ui| {
                let name = st.ed.path().map_or("untitled".into(), |p| p.display().to_string());
                ui.strong(format!("{name}{}", if st.ed.is_dirty() { " •" } else { "" }));
                ui.separator();
                let testing = st.test.is_some();
                ui.add_enabled_ui(!testing, |ui| {
                    if ui.add_enabled(st.ed.can_undo(), egui::Button::new("undo")).on_hover_text("Ctrl+Z").clicked() {
                        st.ed.undo();
                    }
                    if ui.add_enabled(st.ed.can_redo(), egui::Button::new("redo")).on_hover_text("Ctrl+Y").clicked() {
                        st.ed.redo();
                    }
                    if ui.button("save").on_hover_text("Ctrl+S").clicked() {
                        if st.ed.path().is_some() {
                            save(st, None);
                        } else {
                            st.save_as = Some("levels/untitled.ron".into());
                        }
                    }
                    if ui.button("save as…").on_hover_text("Ctrl+Shift+S").clicked() {
                        st.save_as = Some(st.ed.path().map_or("levels/untitled.ron".into(), |p| p.display().to_string()));
                    }
                    ui.separator();
                    if ui.button("add clutter").on_hover_text("A (at the pointer)").clicked() {
                        st.apply(Edit::AddClutter(ClutterItem { x: 400.0, y: 400.0, angle: 0.0, w: 40.0, h: 40.0, mass: None }));
                    }
                    let clutter_sel = matches!(st.selected, Some(Target::Clutter(_)));
                    if ui.add_enabled(clutter_sel, egui::Button::new("duplicate")).on_hover_text("Ctrl+D").clicked()
                        && let Some(Target::Clutter(i)) = st.selected
                    {
                        st.apply(Edit::DuplicateClutter(i));
                    }
                    if ui.add_enabled(clutter_sel, egui::Button::new("delete")).on_hover_text("Delete").clicked()
                        && let Some(Target::Clutter(i)) = st.selected
                    {
                        st.apply(Edit::DeleteClutter(i));
                        st.selected = None;
                    }
                });
                ui.separator();
                ui.label("Shift: snap to 10 px / 15°");
            });
        })
        .response
        .rect
        .height();

    let left = egui::Panel::left("config")
        .resizable(true)
        .default_size(390.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                ui.heading("Level");
                ui.label(format!("name: {}", st.ed.level().name));
                ui.separator();
                ui.heading("Config (SPEC §7)");
                ui.add_enabled_ui(st.test.is_none(), |ui| {
                    egui::Grid::new("config").num_columns(3).striped(true).show(ui, |ui| {
                        for (p, (_, v)) in PARAMS.iter().zip(st.ed.level().config.pairs()) {
                            config_row(ui, st, p, v);
                        }
                    });
                });
                if st.ed.level().config.randomise {
                    ui.separator();
                    ui.label("Randomised: every episode draws its own layout.");
                    ui.horizontal(|ui| {
                        if ui.button("roll").on_hover_text("preview the next episode seed").clicked() {
                            st.preview_seed = crate::util::splitmix64(st.preview_seed);
                        }
                        ui.label(format!("preview seed {}", st.preview_seed));
                    });
                }
                ui.separator();
                ui.label(egui::RichText::new("Values take effect on Enter or when the field loses focus; a refused value stays red with the reason.").small());
            });
        })
        .response
        .rect
        .width();

    let right = egui::Panel::right("side")
        .resizable(true)
        .default_size(320.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                if let Some(live) = st.live() {
                    ui.heading("Test run");
                    let mut agent_view = table.agent_view;
                    live.panel(ui, &mut agent_view);
                    table.agent_view = agent_view;
                    if ui.button("stop (Esc): back to editing").clicked() {
                        stop_test(st);
                    }
                    return;
                }
                ui.heading("Agent's view");
                ui.label(format!("after reset and no-ops, episode seed {}", st.obs.seed));
                let img = st.obs.frame.as_ref().and_then(|(f, c)| super::color_image(f, *c));
                show_frame(ui, &mut st.obs.tex, "edit-obs", img, 252.0);
                if let Some(e) = &st.obs.error {
                    ui.colored_label(egui::Color32::LIGHT_RED, e);
                }
                ui.separator();
                ui.heading("Selection");
                match st.selected.and_then(|t| body(st.ed.level(), t).map(|b| (t, b))) {
                    Some((t, (c, a, w, h))) => {
                        ui.label(format!("{}: x {:.1}, y {:.1}, angle {:.1}°", t, c.x, c.y, a.to_degrees()));
                        if let Target::Clutter(_) = t {
                            ui.label(format!("size {w:.1} × {h:.1} px"));
                        }
                    }
                    None => {
                        ui.label("none: click a body");
                    }
                }
                ui.separator();
                ui.heading("Warnings");
                let warnings = st.ed.warnings();
                if warnings.is_empty() {
                    ui.label("none");
                }
                for w in warnings {
                    let text = match w {
                        Warning::Overlap(a, b) => format!("{a} overlaps {b}"),
                        Warning::OutOfBounds(n) => format!("{n} is outside the world (saving is refused)"),
                    };
                    ui.colored_label(egui::Color32::from_rgb(255, 170, 60), text);
                }
                ui.separator();
                ui.heading("Test run");
                ui.horizontal(|ui| {
                    ui.selectable_value(&mut st.driver, Driver::Keyboard, "keyboard");
                    ui.selectable_value(&mut st.driver, Driver::Random, "random");
                    ui.selectable_value(&mut st.driver, Driver::Expert, "expert");
                    let onnx = matches!(st.driver, Driver::Onnx(_));
                    if ui.selectable_label(onnx, "ONNX").clicked() && !onnx {
                        st.driver = Driver::Onnx("models/".into());
                    }
                });
                if let Driver::Onnx(p) = &mut st.driver {
                    ui.add(egui::TextEdit::singleline(p).hint_text("model.onnx"));
                }
                ui.horizontal(|ui| {
                    let mut on = st.record.is_some();
                    if ui.checkbox(&mut on, "record to").changed() {
                        let name = &st.ed.level().name;
                        st.record = on.then(|| format!("{}-test.mcap", if name.is_empty() { "level" } else { name }));
                    }
                    if let Some(p) = &mut st.record {
                        ui.add(egui::TextEdit::singleline(p).hint_text("run.mcap"));
                    }
                });
                if ui.button("▶ test run (F5)").clicked() {
                    start_test(st);
                }
            });
        })
        .response
        .rect
        .width();

    let bottom = egui::Panel::bottom("status")
        .show(&mut root, |ui| {
            ui.horizontal(|ui| {
                match &st.status {
                    Some((true, m)) => ui.colored_label(egui::Color32::LIGHT_GREEN, m),
                    Some((false, m)) => ui.colored_label(egui::Color32::LIGHT_RED, m),
                    None => ui.label(""),
                };
                if let Some(p) = st.cursor {
                    ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| ui.monospace(format!("x {:6.1}  y {:6.1}", p.x, p.y)));
                }
            });
        })
        .response
        .rect
        .height();

    if let Some(mut path) = st.save_as.take() {
        let mut keep = true;
        egui::Modal::new(egui::Id::new("save-as")).show(&ctx, |ui| {
            ui.heading("Save as");
            let r = ui.add(egui::TextEdit::singleline(&mut path).desired_width(360.0));
            r.request_focus();
            ui.horizontal(|ui| {
                if ui.button("save").clicked() || (r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter))) {
                    save(st, Some(PathBuf::from(path.trim())));
                    keep = false;
                }
                if ui.button("cancel").clicked() || ui.input(|i| i.key_pressed(egui::Key::Escape)) {
                    keep = false;
                }
            });
        });
        if keep {
            st.save_as = Some(path);
        }
    }

    if st.quit_dialog {
        egui::Modal::new(egui::Id::new("quit")).show(&ctx, |ui| {
            ui.heading("Unsaved changes");
            ui.label(format!("{} has changes that are not saved.", st.ed.path().map_or("The level".into(), |p| p.display().to_string())));
            ui.horizontal(|ui| {
                if ui.button("save and quit").clicked() {
                    if st.ed.path().is_some() {
                        save(st, None);
                        if !st.ed.is_dirty() {
                            exit.write(AppExit::Success);
                        }
                    } else {
                        st.save_as = Some("levels/untitled.ron".into());
                    }
                    st.quit_dialog = false;
                }
                if ui.button("discard changes and quit").clicked() {
                    exit.write(AppExit::Success);
                }
                if ui.button("cancel").clicked() {
                    st.quit_dialog = false;
                }
            });
        });
    }

    pass.end(&ctx, left, right, top, bottom);
    Ok(())
}
