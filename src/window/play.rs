//! `bge play LEVEL [--policy P]`: watch a policy act live, or drive with the keyboard.
//! See [`super::live`] for the keys.

use super::live::Live;
use super::script::{QuitRequested, Script};
use super::table::TableScene;
use super::{UiFocus, UiPass, base_app, run_app};
use crate::cli::window::PlayArgs;
use crate::level::Level;
use crate::policy::{PolicySpec, Selection};
use bevy::prelude::*;
use bevy_egui::{EguiPrimaryContextPass, egui};
use std::process::ExitCode;

/// The live session of `bge play` (behind a mutex: a policy may be `Send` without
/// being `Sync`; systems reach it through `&mut`, so the lock is never taken).
#[derive(Resource)]
pub struct Playing(std::sync::Mutex<Live>);

impl Playing {
    fn live(&mut self) -> &mut Live {
        self.0.get_mut().unwrap_or_else(|e| e.into_inner())
    }
}

/// Opens the live window.
pub fn run(a: PlayArgs) -> anyhow::Result<ExitCode> {
    let level = Level::load(&a.level)?.with_sets(&a.level, &a.overrides)?;
    let spec = a.policy.as_deref().map(|p| PolicySpec::parse(p, if a.sample { Selection::Sample } else { Selection::Greedy }));
    let script = a.script.as_deref().map(Script::load).transpose()?;
    // The policy is checked against the level before any window opens.
    let agent = spec.as_ref().map(|s| Live::load_agent(s, &level)).transpose()?;
    super::check_display()?;
    // The app before the environment: its task pools are the process's (the env uses them).
    let mut app = base_app(&format!("bge play — {}", a.level.display()), script);
    let mut live = Live::with_agent(level, agent, a.seed)?;
    if let Some(path) = &a.record {
        live.record_to(path)?;
    }
    if let Some(addr) = &a.live {
        live.live_to(std::sync::Arc::new(crate::live::serve(addr, crate::live::DEFAULT_RATE)?))?;
    }
    live.paused = a.paused;
    app.insert_resource(Playing(std::sync::Mutex::new(live)));
    app.world_mut().resource_mut::<TableScene>().agent_view = a.agent_view;
    app.add_systems(Update, (advance, finish_recording_on_quit, super::quit_on_request).chain());
    app.add_systems(EguiPrimaryContextPass, ui);
    Ok(run_app(app))
}

fn advance(
    time: Res<Time>,
    keys: Res<ButtonInput<KeyCode>>,
    focus: Res<UiFocus>,
    mut p: ResMut<Playing>,
    mut table: ResMut<TableScene>,
    mut quit: ResMut<QuitRequested>,
) {
    if !focus.keyboard {
        if keys.just_pressed(KeyCode::KeyV) {
            table.agent_view = !table.agent_view;
        }
        if keys.any_just_pressed([KeyCode::KeyQ, KeyCode::Escape]) {
            quit.0 = true;
        }
    }
    p.live().update(time.delta_secs(), &keys, focus.keyboard);
    table.scene = p.live().scene();
}

/// Closes the recording before the app exits (dropping the session would too; this says
/// where it went).
fn finish_recording_on_quit(quit: Res<QuitRequested>, mut p: ResMut<Playing>) {
    if !quit.0 {
        return;
    }
    match p.live().finish_recording() {
        Some(Ok((path, n))) => eprintln!("recorded {n} episodes to {}", path.display()),
        Some(Err(e)) => eprintln!("error: {e}"),
        None => {}
    }
}

fn ui(mut p: ResMut<Playing>, mut table: ResMut<TableScene>, mut pass: UiPass) -> Result {
    let (ctx, mut root) = pass.begin("play")?;
    let mut agent_view = table.agent_view;
    let right = egui::Panel::right("live")
        .resizable(true)
        .default_size(330.0)
        .show(&mut root, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| p.live().panel(ui, &mut agent_view));
        })
        .response
        .rect
        .width();
    if agent_view != table.agent_view {
        table.agent_view = agent_view;
    }
    pass.end(&ctx, 0.0, right, 0.0, 0.0);
    Ok(())
}
