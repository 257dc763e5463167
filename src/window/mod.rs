//! The window tools (cargo feature `window`): `bge replay`, `bge play` and `bge edit`.
//!
//! Each is a Bevy app on bevy's trimmed 2-D stack with a bevy_egui UI. They share:
//! - [`table`]: the table drawn from a [`crate::observe::Scene`] (one entity per part),
//!   with the fixed world view or the agent-centric view;
//! - [`script`]: scripted mouse/keyboard input and screenshots, fed through Bevy's own
//!   input messages (used by the tests under Xvfb, and for demos);
//! - [`live`]: an environment stepped in real time by the keyboard, a random agent or an
//!   ONNX policy (`bge play`, and the editor's test run).

pub mod edit;
pub mod live;
pub mod play;
pub mod replay;
pub mod script;
pub mod table;

use bevy::camera::visibility::RenderLayers;
use bevy::camera::{CameraOutputMode, ClearColorConfig};
use bevy::ecs::system::SystemParam;
use bevy::prelude::*;
use bevy::render::render_resource::BlendState;
use bevy::window::{PrimaryWindow, WindowCloseRequested};
use bevy_egui::{EguiContexts, EguiGlobalSettings, EguiPlugin, PrimaryEguiContext, egui};
use std::process::ExitCode;

/// Whether egui has the pointer or the keyboard (set by each tool's UI pass; the
/// table's mouse and shortcut handling stand back while it does).
#[derive(Resource, Default, Debug, Clone, Copy)]
pub struct UiFocus {
    /// The pointer is over (or dragging) a panel.
    pub pointer: bool,
    /// A text field has the keyboard.
    pub keyboard: bool,
}

impl UiFocus {
    /// Reads egui's state at the end of a UI pass.
    pub fn of(ctx: &egui::Context) -> UiFocus {
        UiFocus { pointer: ctx.is_pointer_over_egui() || ctx.egui_is_using_pointer(), keyboard: ctx.egui_wants_keyboard_input() }
    }
}

/// What each tool's UI pass needs: the egui context, the focus it reports back to the
/// table's input handling, and the world camera, fitted into what the panels leave free.
#[derive(SystemParam)]
pub struct UiPass<'w, 's> {
    contexts: EguiContexts<'w, 's>,
    focus: ResMut<'w, UiFocus>,
    camera: Query<'w, 's, &'static mut Camera, With<table::WorldCamera>>,
    window: Query<'w, 's, &'static Window, With<PrimaryWindow>>,
}

impl UiPass<'_, '_> {
    /// Starts the pass: the context, and a root `Ui` over the whole window for the panels.
    pub fn begin(&mut self, id: &'static str) -> Result<(egui::Context, egui::Ui)> {
        let ctx = self.contexts.ctx_mut()?.clone();
        let root = egui::Ui::new(ctx.clone(), id.into(), egui::UiBuilder::new().layer_id(egui::LayerId::background()).max_rect(ctx.viewport_rect()));
        Ok((ctx, root))
    }

    /// Ends it: records whether egui has the pointer or the keyboard, and fits the table
    /// into the window less the panels' sizes (logical px).
    pub fn end(&mut self, ctx: &egui::Context, left: f32, right: f32, top: f32, bottom: f32) {
        *self.focus = UiFocus::of(ctx);
        if let (Ok(mut cam), Ok(win)) = (self.camera.single_mut(), self.window.single()) {
            table::fit_viewport(&mut cam, win, left, right, top, bottom);
        }
    }
}

/// Refuses early, with a clear message, when there is no display to open a window on
/// (winit would otherwise panic while the app is built).
pub fn check_display() -> anyhow::Result<()> {
    if cfg!(target_os = "linux") && ["DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"].iter().all(|v| std::env::var_os(v).is_none_or(|s| s.is_empty())) {
        anyhow::bail!(
            "no display to open a window on (DISPLAY and WAYLAND_DISPLAY are unset): run it in a desktop session, or headless under Xvfb: `xvfb-run -a bge …`"
        );
    }
    Ok(())
}

/// A Bevy app with a window, egui, the table and the script runner.
pub fn base_app(title: &str, script: Option<script::Script>) -> App {
    let mut app = App::new();
    app.add_plugins(
        DefaultPlugins
            .set(WindowPlugin {
                primary_window: Some(Window { title: title.into(), resolution: (1360, 880).into(), ..default() }),
                close_when_requested: false,
                ..default()
            })
            .set(bevy::log::LogPlugin { filter: "wgpu=error,naga=warn,bevy_render=warn,bevy_winit=warn,bevy_egui=warn".into(), ..default() }),
    );
    app.insert_resource(ClearColor(Color::srgb(0.15, 0.15, 0.17)));
    app.add_plugins(EguiPlugin::default());
    // The world camera draws the table into a viewport; egui gets its own camera over the
    // whole window (as in bevy_egui's side-panel example).
    app.world_mut().resource_mut::<EguiGlobalSettings>().auto_create_primary_context = false;
    app.init_resource::<UiFocus>();
    app.add_systems(Startup, egui_camera);
    app.add_systems(Update, close_requested);
    table::plugin(&mut app);
    script::plugin(&mut app, script);
    app
}

fn egui_camera(mut commands: Commands) {
    commands.spawn((
        PrimaryEguiContext,
        Camera2d,
        RenderLayers::none(),
        Camera {
            order: 1,
            output_mode: CameraOutputMode::Write { blend_state: Some(BlendState::ALPHA_BLENDING), clear_color: ClearColorConfig::None },
            clear_color: ClearColorConfig::Custom(Color::NONE),
            ..default()
        },
    ));
}

/// The window's close button is a quit request (each tool decides what quitting means).
fn close_requested(mut closes: MessageReader<WindowCloseRequested>, mut quit: ResMut<script::QuitRequested>) {
    if closes.read().count() > 0 {
        quit.0 = true;
    }
}

/// Quits at once on a quit request (the replay tool and the live window have nothing to lose).
pub fn quit_on_request(quit: Res<script::QuitRequested>, mut exit: MessageWriter<AppExit>) {
    if quit.0 {
        exit.write(AppExit::Success);
    }
}

/// Runs an app to its end; the exit code is the app's.
pub fn run_app(mut app: App) -> ExitCode {
    match app.run() {
        AppExit::Success => ExitCode::SUCCESS,
        AppExit::Error(code) => ExitCode::from(code.get()),
    }
}

/// A line plot of `values` with a cursor at `cursor`; a click or drag on it returns the
/// index under the pointer (to seek there).
pub fn plot(ui: &mut egui::Ui, label: &str, values: &[f32], cursor: usize, colour: egui::Color32) -> Option<usize> {
    let width = ui.available_width().max(100.0);
    let (rect, resp) = ui.allocate_exact_size(egui::vec2(width, 90.0), egui::Sense::click_and_drag());
    let p = ui.painter_at(rect);
    p.rect_filled(rect, 2.0, egui::Color32::from_gray(28));
    let (lo, hi) = values.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo.is_finite() && hi.is_finite() { (lo.min(0.0), hi.max(0.0)) } else { (0.0, 1.0) };
    let span = if hi - lo > 1e-6 { hi - lo } else { 1.0 };
    let n = values.len().max(2) - 1;
    let x_of = |i: usize| rect.left() + 4.0 + (rect.width() - 8.0) * i as f32 / n as f32;
    let y_of = |v: f32| rect.bottom() - 14.0 - (rect.height() - 28.0) * (v - lo) / span;
    p.line_segment([egui::pos2(rect.left(), y_of(0.0)), egui::pos2(rect.right(), y_of(0.0))], egui::Stroke::new(1.0, egui::Color32::from_gray(70)));
    let pts: Vec<egui::Pos2> = values.iter().enumerate().map(|(i, &v)| egui::pos2(x_of(i), y_of(v))).collect();
    if pts.len() >= 2 {
        p.add(egui::Shape::line(pts, egui::Stroke::new(1.5, colour)));
    }
    if !values.is_empty() {
        let x = x_of(cursor.min(values.len() - 1));
        p.line_segment([egui::pos2(x, rect.top()), egui::pos2(x, rect.bottom())], egui::Stroke::new(1.0, egui::Color32::WHITE));
    }
    let font = egui::FontId::monospace(11.0);
    let now = values.get(cursor).copied().unwrap_or(0.0);
    p.text(rect.left_top() + egui::vec2(4.0, 2.0), egui::Align2::LEFT_TOP, format!("{label}: {now:.3}"), font.clone(), egui::Color32::LIGHT_GRAY);
    p.text(rect.right_top() + egui::vec2(-4.0, 2.0), egui::Align2::RIGHT_TOP, format!("max {hi:.2}"), font.clone(), egui::Color32::GRAY);
    p.text(rect.right_bottom() + egui::vec2(-4.0, -2.0), egui::Align2::RIGHT_BOTTOM, format!("min {lo:.2}"), font, egui::Color32::GRAY);
    if (resp.clicked() || resp.dragged())
        && let Some(pos) = resp.interact_pointer_pos()
        && !values.is_empty()
    {
        let f = ((pos.x - rect.left() - 4.0) / (rect.width() - 8.0)).clamp(0.0, 1.0);
        return Some(((f * n as f32).round() as usize).min(values.len() - 1));
    }
    None
}

/// An observation frame (interleaved, 1 or 3 channels) as an egui image.
pub fn color_image(frame: &[u8], channels: usize) -> Option<egui::ColorImage> {
    let side = crate::observe::OBS_SIZE;
    match channels {
        1 if frame.len() == side * side => Some(egui::ColorImage::from_gray([side, side], frame)),
        3 if frame.len() == side * side * 3 => Some(egui::ColorImage::from_rgb([side, side], frame)),
        _ => None,
    }
}

/// Shows an observation frame, scaled up without smoothing, keeping one texture per slot.
pub fn show_frame(ui: &mut egui::Ui, slot: &mut Option<egui::TextureHandle>, name: &str, img: Option<egui::ColorImage>, side: f32) {
    match img {
        Some(img) => {
            let opts = egui::TextureOptions::NEAREST;
            match slot {
                Some(h) => h.set(img, opts),
                None => *slot = Some(ui.ctx().load_texture(name, img, opts)),
            }
            if let Some(h) = slot {
                ui.image((h.id(), egui::vec2(side, side)));
            }
        }
        None => {
            ui.label("(no observation frame)");
        }
    }
}

/// Shows a frame stack (oldest first) as a row of small images, one texture per slot.
pub fn show_stack(ui: &mut egui::Ui, slots: &mut Vec<Option<egui::TextureHandle>>, name: &str, frames: Vec<egui::ColorImage>) {
    if frames.is_empty() {
        return;
    }
    slots.resize_with(frames.len(), || None);
    let side = ((ui.available_width() - 6.0 * frames.len() as f32) / frames.len() as f32).clamp(24.0, 84.0);
    ui.horizontal(|ui| {
        for (i, (img, slot)) in frames.into_iter().zip(slots.iter_mut()).enumerate() {
            ui.vertical(|ui| {
                show_frame(ui, slot, &format!("{name}-{i}"), Some(img), side);
            });
        }
    });
}
