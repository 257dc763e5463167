//! Scripted input for the window tools (`--script FILE`): mouse and keyboard events fed
//! into Bevy's own input messages, exactly where the windowing backend puts real ones, so
//! a script drives the same code paths as a person (egui included). Also screenshots
//! (`Screenshot` written as PNG) and quitting, so tests and demos need no human.
//!
//! One command per line; `#` starts a comment:
//!
//! | command | does |
//! |---|---|
//! | `wait N` | lets N frames pass |
//! | `cursor X Y` | moves the mouse to window position (X, Y), logical px from the top left |
//! | `cursor-world X Y` | moves the mouse over world point (X, Y) of the table |
//! | `cursor-widget NAME` | moves the mouse to the centre of a widget the tool names (e.g. the editor's `config.max_timesteps` field); an unknown name ends the run with an error |
//! | `press left\|right\|middle` / `release …` | a mouse button |
//! | `key K [K …]` | presses the keys together (a chord, e.g. `key ControlLeft KeyS`) and releases them on the next frame |
//! | `hold K` / `up K` | presses / releases one key |
//! | `type TEXT` | types text into the focused text field |
//! | `screenshot FILE.png` | saves the window as a PNG, then goes on |
//! | `quit` | leaves (through the tool's own quit path: unsaved changes are asked about) |
//! | `exit` | leaves at once |
//!
//! Key names are Bevy's `KeyCode` names (`KeyS`, `Space`, `ArrowLeft`, `ControlLeft`, …).

use super::table::WorldCamera;
use bevy::input::ButtonState;
use bevy::input::keyboard::{Key, KeyboardInput};
use bevy::input::mouse::MouseButtonInput;
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured};
use bevy::window::{CursorMoved, PrimaryWindow, WindowEvent};
use std::path::{Path, PathBuf};

/// One scripted command.
#[derive(Debug, Clone, PartialEq)]
pub enum Cmd {
    /// Let frames pass.
    Wait(u32),
    /// Mouse to a window position (logical px).
    Cursor(Vec2),
    /// Mouse over a world point.
    CursorWorld(Vec2),
    /// Mouse to the centre of a named widget ([`Widgets`]).
    CursorWidget(String),
    /// A mouse button goes down.
    Press(MouseButton),
    /// A mouse button goes up.
    Release(MouseButton),
    /// Keys pressed together, released on the next frame.
    Chord(Vec<KeyCode>),
    /// A key goes down.
    Hold(KeyCode),
    /// A key goes up.
    Up(KeyCode),
    /// Text typed.
    Type(String),
    /// Save a screenshot.
    Screenshot(PathBuf),
    /// Quit through the tool's quit path.
    Quit,
    /// Quit at once.
    Exit,
}

/// A script being played.
#[derive(Resource, Debug)]
pub struct Script {
    path: PathBuf,
    cmds: Vec<(usize, Cmd)>,
    next: usize,
    wait: u32,
    release: Vec<KeyCode>,
    shooting: Option<PathBuf>,
    /// Set once a screenshot has been written (or failed).
    shot_done: bool,
    /// A screenshot could not be written, or a widget was not found: the message.
    pub failed: Option<String>,
}

/// Where a tool drew its named widgets in the latest frame (window logical px: egui
/// points at bevy_egui's default scale), so a script can point at a widget by name
/// (`cursor-widget NAME`) instead of at coordinates that move with the layout.
#[derive(Resource, Default, Debug)]
pub struct Widgets(pub std::collections::BTreeMap<String, Vec2>);

/// Raised when a script says `quit`: each tool handles it as its own quit request.
#[derive(Resource, Default, Debug)]
pub struct QuitRequested(pub bool);

fn key_code(name: &str) -> Option<KeyCode> {
    use KeyCode::*;
    let k = match name {
        "Space" => Space,
        "Enter" => Enter,
        "Escape" => Escape,
        "Tab" => Tab,
        "Backspace" => Backspace,
        "Delete" => Delete,
        "Home" => Home,
        "End" => End,
        "PageUp" => PageUp,
        "PageDown" => PageDown,
        "ArrowLeft" => ArrowLeft,
        "ArrowRight" => ArrowRight,
        "ArrowUp" => ArrowUp,
        "ArrowDown" => ArrowDown,
        "ShiftLeft" => ShiftLeft,
        "ShiftRight" => ShiftRight,
        "ControlLeft" => ControlLeft,
        "ControlRight" => ControlRight,
        "AltLeft" => AltLeft,
        "Equal" => Equal,
        "Minus" => Minus,
        "BracketLeft" => BracketLeft,
        "BracketRight" => BracketRight,
        "F1" => F1,
        "F2" => F2,
        "F3" => F3,
        "F4" => F4,
        "F5" => F5,
        "F6" => F6,
        "F7" => F7,
        "F8" => F8,
        "F9" => F9,
        "F10" => F10,
        "F11" => F11,
        "F12" => F12,
        _ => {
            if let Some(c) = name.strip_prefix("Key").filter(|c| c.len() == 1) {
                return letter(c.chars().next()?);
            }
            if let Some(d) = name.strip_prefix("Digit").filter(|c| c.len() == 1) {
                return digit(d.chars().next()?);
            }
            return None;
        }
    };
    Some(k)
}

fn letter(c: char) -> Option<KeyCode> {
    use KeyCode::*;
    const L: [KeyCode; 26] = [
        KeyA, KeyB, KeyC, KeyD, KeyE, KeyF, KeyG, KeyH, KeyI, KeyJ, KeyK, KeyL, KeyM, KeyN, KeyO, KeyP, KeyQ, KeyR, KeyS, KeyT, KeyU, KeyV, KeyW, KeyX, KeyY,
        KeyZ,
    ];
    let c = c.to_ascii_uppercase();
    c.is_ascii_uppercase().then(|| L[(c as u8 - b'A') as usize])
}

fn digit(c: char) -> Option<KeyCode> {
    use KeyCode::*;
    const D: [KeyCode; 10] = [Digit0, Digit1, Digit2, Digit3, Digit4, Digit5, Digit6, Digit7, Digit8, Digit9];
    c.to_digit(10).map(|d| D[d as usize])
}

/// The logical key a key code types (what egui reads for shortcuts and text).
fn logical(code: KeyCode, shift: bool) -> Key {
    use KeyCode::*;
    match code {
        Space => Key::Space,
        Enter => Key::Enter,
        Escape => Key::Escape,
        Tab => Key::Tab,
        Backspace => Key::Backspace,
        Delete => Key::Delete,
        Home => Key::Home,
        End => Key::End,
        PageUp => Key::PageUp,
        PageDown => Key::PageDown,
        ArrowLeft => Key::ArrowLeft,
        ArrowRight => Key::ArrowRight,
        ArrowUp => Key::ArrowUp,
        ArrowDown => Key::ArrowDown,
        ShiftLeft | ShiftRight => Key::Shift,
        ControlLeft | ControlRight => Key::Control,
        AltLeft => Key::Alt,
        F1 => Key::F1,
        F2 => Key::F2,
        F3 => Key::F3,
        F4 => Key::F4,
        F5 => Key::F5,
        F6 => Key::F6,
        F7 => Key::F7,
        F8 => Key::F8,
        F9 => Key::F9,
        F10 => Key::F10,
        F11 => Key::F11,
        F12 => Key::F12,
        Equal => Key::Character("=".into()),
        Minus => Key::Character("-".into()),
        other => {
            let name = format!("{other:?}");
            let ch = name.strip_prefix("Key").or_else(|| name.strip_prefix("Digit")).unwrap_or("");
            let ch = if shift { ch.to_uppercase() } else { ch.to_lowercase() };
            Key::Character(ch.into())
        }
    }
}

fn button(name: &str) -> Option<MouseButton> {
    match name {
        "left" => Some(MouseButton::Left),
        "right" => Some(MouseButton::Right),
        "middle" => Some(MouseButton::Middle),
        _ => None,
    }
}

impl Script {
    /// Reads a script; errors name the file and line.
    pub fn load(path: &Path) -> anyhow::Result<Script> {
        let text = crate::util::read_text_bounded(path, crate::limits::MAX_DATA_BYTES).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Script::parse(&text, path)
    }

    /// Parses a script's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> anyhow::Result<Script> {
        let mut cmds = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let err = |m: String| anyhow::anyhow!("{}:{}: {m}", path.display(), i + 1);
            let (word, rest) = line.split_once(char::is_whitespace).map_or((line, ""), |(a, b)| (a, b.trim()));
            let args: Vec<&str> = rest.split_whitespace().collect();
            let xy = || -> anyhow::Result<Vec2> {
                match args.as_slice() {
                    [x, y] => match (x.parse::<f32>(), y.parse::<f32>()) {
                        (Ok(x), Ok(y)) if x.is_finite() && y.is_finite() => Ok(Vec2::new(x, y)),
                        _ => Err(err(format!("`{word}` wants two numbers, found `{rest}`"))),
                    },
                    _ => Err(err(format!("`{word}` wants two numbers, found `{rest}`"))),
                }
            };
            let one_key = || -> anyhow::Result<KeyCode> {
                match args.as_slice() {
                    [k] => key_code(k).ok_or_else(|| err(format!("unknown key `{k}` (Bevy KeyCode names: KeyS, Space, ArrowLeft, ControlLeft, …)"))),
                    _ => Err(err(format!("`{word}` wants one key name"))),
                }
            };
            let cmd = match word {
                "wait" => Cmd::Wait(rest.parse().map_err(|_| err(format!("`wait` wants a frame count, found `{rest}`")))?),
                "cursor" => Cmd::Cursor(xy()?),
                "cursor-world" => Cmd::CursorWorld(xy()?),
                "cursor-widget" if !rest.is_empty() => Cmd::CursorWidget(rest.to_string()),
                "press" | "release" => {
                    let b = button(rest).ok_or_else(|| err(format!("unknown mouse button `{rest}` (left, right, middle)")))?;
                    if word == "press" { Cmd::Press(b) } else { Cmd::Release(b) }
                }
                "key" => {
                    if args.is_empty() {
                        return Err(err("`key` wants at least one key name".into()));
                    }
                    let keys = args.iter().map(|k| key_code(k).ok_or_else(|| err(format!("unknown key `{k}`")))).collect::<anyhow::Result<Vec<_>>>()?;
                    Cmd::Chord(keys)
                }
                "hold" => Cmd::Hold(one_key()?),
                "up" => Cmd::Up(one_key()?),
                "type" => Cmd::Type(rest.to_string()),
                "screenshot" if !rest.is_empty() => Cmd::Screenshot(PathBuf::from(rest)),
                "quit" => Cmd::Quit,
                "exit" => Cmd::Exit,
                other => return Err(err(format!("unknown command `{other}`"))),
            };
            cmds.push((i + 1, cmd));
        }
        Ok(Script { path: path.to_owned(), cmds, next: 0, wait: 0, release: Vec::new(), shooting: None, shot_done: false, failed: None })
    }

    /// Whether every command has run.
    pub fn finished(&self) -> bool {
        self.next >= self.cmds.len() && self.shooting.is_none()
    }
}

/// Adds the script runner (when a script is given) and the quit flag.
pub fn plugin(app: &mut App, script: Option<Script>) {
    app.init_resource::<QuitRequested>().init_resource::<Widgets>();
    if let Some(s) = script {
        app.insert_resource(s).add_systems(PreUpdate, run_script.before(bevy::input::InputSystems));
    }
}

#[allow(clippy::too_many_arguments)]
fn run_script(
    mut commands: Commands,
    mut script: ResMut<Script>,
    mut window: Query<(Entity, &mut Window), With<PrimaryWindow>>,
    camera: Query<(&Camera, &GlobalTransform), With<WorldCamera>>,
    widgets: Res<Widgets>,
    mut cursor: MessageWriter<CursorMoved>,
    mut mouse: MessageWriter<MouseButtonInput>,
    mut keys: MessageWriter<KeyboardInput>,
    mut window_events: MessageWriter<WindowEvent>,
    mut quit: ResMut<QuitRequested>,
    mut exit: MessageWriter<AppExit>,
) {
    let Ok((win, mut w)) = window.single_mut() else { return };
    // A person typing has the window focused; under Xvfb (no window manager) nothing gives
    // it focus, and egui ignores the keyboard of an unfocused window.
    if !w.focused {
        w.focused = true;
    }
    let mut shift = false;
    // As bevy_winit does: each typed message, and the same in the ordered WindowEvent
    // stream (bevy_egui reads the pointer from that one).
    let key_msg = |keys: &mut MessageWriter<KeyboardInput>, events: &mut MessageWriter<WindowEvent>, code: KeyCode, state: ButtonState, shift: bool| {
        let logical_key = logical(code, shift);
        let text = match (&logical_key, state) {
            (Key::Character(c), ButtonState::Pressed) => Some(c.clone()),
            (Key::Space, ButtonState::Pressed) => Some(" ".into()),
            _ => None,
        };
        let m = KeyboardInput { key_code: code, logical_key, state, text, repeat: false, window: win };
        events.write(WindowEvent::KeyboardInput(m.clone()));
        keys.write(m);
    };
    let move_to = |w: &mut Window, cursor: &mut MessageWriter<CursorMoved>, events: &mut MessageWriter<WindowEvent>, p: Vec2| {
        w.set_cursor_position(Some(p));
        let m = CursorMoved { window: win, position: p, delta: None };
        events.write(WindowEvent::CursorMoved(m.clone()));
        cursor.write(m);
    };
    for code in std::mem::take(&mut script.release) {
        key_msg(&mut keys, &mut window_events, code, ButtonState::Released, false);
    }
    if let Some(path) = &script.shooting {
        if !script.shot_done {
            return;
        }
        info!("script: screenshot {}", path.display());
        script.shooting = None;
    }
    if script.wait > 0 {
        script.wait -= 1;
        return;
    }
    while let Some((line, cmd)) = script.cmds.get(script.next).cloned() {
        script.next += 1;
        match cmd {
            Cmd::Wait(n) => {
                script.wait = n.saturating_sub(1);
                return;
            }
            Cmd::Cursor(p) => move_to(&mut w, &mut cursor, &mut window_events, p),
            Cmd::CursorWorld(p) => {
                let Ok((cam, gt)) = camera.single() else { return };
                match cam.world_to_viewport(gt, p.extend(0.0)) {
                    Ok(v) => move_to(&mut w, &mut cursor, &mut window_events, v),
                    Err(e) => warn!("{}:{line}: world point {p} is not on screen: {e:?}", script.path.display()),
                }
            }
            Cmd::CursorWidget(name) => match widgets.0.get(&name) {
                Some(&p) => move_to(&mut w, &mut cursor, &mut window_events, p),
                None => {
                    let known: Vec<&str> = widgets.0.keys().map(String::as_str).collect();
                    error!("{}:{line}: no widget named `{name}` on screen (named: {})", script.path.display(), known.join(", "));
                    script.failed = Some(format!("no widget named `{name}`"));
                    exit.write(AppExit::from_code(3));
                    return;
                }
            },
            Cmd::Press(b) | Cmd::Release(b) => {
                let state = if matches!(cmd, Cmd::Press(_)) { ButtonState::Pressed } else { ButtonState::Released };
                let m = MouseButtonInput { button: b, state, window: win };
                window_events.write(WindowEvent::MouseButtonInput(m));
                mouse.write(m);
                // One button change per frame, as a real pointer makes them.
                return;
            }
            Cmd::Chord(codes) => {
                for c in &codes {
                    shift |= matches!(c, KeyCode::ShiftLeft | KeyCode::ShiftRight);
                    key_msg(&mut keys, &mut window_events, *c, ButtonState::Pressed, shift);
                }
                script.release = codes.into_iter().rev().collect();
                return;
            }
            Cmd::Hold(c) => key_msg(&mut keys, &mut window_events, c, ButtonState::Pressed, false),
            Cmd::Up(c) => key_msg(&mut keys, &mut window_events, c, ButtonState::Released, false),
            Cmd::Type(t) => {
                for ch in t.chars() {
                    let m = KeyboardInput {
                        key_code: KeyCode::Unidentified(bevy::input::keyboard::NativeKeyCode::Unidentified),
                        logical_key: Key::Character(ch.to_string().into()),
                        state: ButtonState::Pressed,
                        text: Some(ch.to_string().into()),
                        repeat: false,
                        window: win,
                    };
                    window_events.write(WindowEvent::KeyboardInput(m.clone()));
                    keys.write(m);
                }
                return;
            }
            Cmd::Screenshot(path) => {
                script.shooting = Some(path.clone());
                script.shot_done = false;
                commands.spawn(Screenshot::primary_window()).observe(move |captured: On<ScreenshotCaptured>, mut script: ResMut<Script>| {
                    if let Err(e) = save_png(&captured.image, &path) {
                        error!("{e}");
                        script.failed = Some(e);
                    }
                    script.shot_done = true;
                });
                return;
            }
            Cmd::Quit => {
                quit.0 = true;
                return;
            }
            Cmd::Exit => {
                exit.write(AppExit::Success);
                return;
            }
        }
    }
}

/// Writes a captured window image as an RGB PNG (atomically).
pub fn save_png(image: &Image, path: &Path) -> Result<(), String> {
    use bevy::render::render_resource::TextureFormat;
    let (w, h) = (image.width(), image.height());
    let data = image.data.as_ref().ok_or_else(|| format!("{}: the screenshot has no pixels", path.display()))?;
    let bgra = match image.texture_descriptor.format {
        TextureFormat::Bgra8Unorm | TextureFormat::Bgra8UnormSrgb => true,
        TextureFormat::Rgba8Unorm | TextureFormat::Rgba8UnormSrgb => false,
        other => return Err(format!("{}: screenshot format {other:?} is not 8-bit RGBA/BGRA", path.display())),
    };
    if data.len() < (w * h * 4) as usize {
        return Err(format!("{}: the screenshot holds {} bytes for {w}×{h} pixels", path.display(), data.len()));
    }
    let rgb: Vec<u8> = data[..(w * h * 4) as usize].chunks_exact(4).flat_map(|p| if bgra { [p[2], p[1], p[0]] } else { [p[0], p[1], p[2]] }).collect();
    let png = crate::observe::png_rgb(w as usize, h as usize, &rgb).map_err(|e| format!("{}: {e}", path.display()))?;
    crate::util::write_atomic(path, &png).map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_parse_and_errors_name_the_line() {
        let s = Script::parse("# demo\nwait 3\ncursor-world 400 400\npress left\nkey ControlLeft KeyS\nscreenshot a.png\nquit\n", Path::new("s.txt")).unwrap();
        let cmds: Vec<Cmd> = s.cmds.iter().map(|c| c.1.clone()).collect();
        assert_eq!(
            cmds,
            vec![
                Cmd::Wait(3),
                Cmd::CursorWorld(Vec2::new(400.0, 400.0)),
                Cmd::Press(MouseButton::Left),
                Cmd::Chord(vec![KeyCode::ControlLeft, KeyCode::KeyS]),
                Cmd::Screenshot(PathBuf::from("a.png")),
                Cmd::Quit
            ]
        );
        assert_eq!(Script::parse("cursor-widget config.seed\n", Path::new("s.txt")).unwrap().cmds, vec![(1, Cmd::CursorWidget("config.seed".into()))]);
        for (text, want) in [
            ("wait x", "s.txt:1: `wait` wants a frame count"),
            ("\ncursor 1", "s.txt:2: `cursor` wants two numbers"),
            ("key Hyper", "s.txt:1: unknown key `Hyper`"),
            ("press thumb", "s.txt:1: unknown mouse button"),
            ("dance", "s.txt:1: unknown command `dance`"),
        ] {
            let e = Script::parse(text, Path::new("s.txt")).unwrap_err().to_string();
            assert!(e.starts_with(want), "{e}");
        }
    }
}
