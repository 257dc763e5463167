//! The level editor's model, without a window: edits as commands, undo/redo, validation
//! and warnings, snapping, previews of randomised layouts, and atomic saves. The window
//! front end (`bge edit`, `crate::window::edit`) drives this through the same commands.

use crate::config::{ConfigError, EnvConfig, Value};
use crate::level::{ClutterItem, Layout, Level, LevelError, Point, Pose};
use crate::sim::spawn::{self, DrawSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// What an edit acts on: a body of the scene ([`crate::sim::BodyId`], named as everywhere).
pub use crate::sim::BodyId as Target;

/// One edit of a level.
#[derive(Debug, Clone, PartialEq)]
pub enum Edit {
    /// Move a body's centre to (x, y).
    Move(Target, f32, f32),
    /// Set a body's angle (radians); the target has none.
    Rotate(Target, f32),
    /// Set a clutter item's sides.
    Resize(usize, f32, f32),
    /// Add a clutter item (and count it in `clutter_items`).
    AddClutter(ClutterItem),
    /// Copy clutter item `i`, offset by 20 px.
    DuplicateClutter(usize),
    /// Remove clutter item `i`.
    DeleteClutter(usize),
    /// Set a config key. Turning `randomise` off gives the level a layout (the one its
    /// seed draws); turning it on drops the layout.
    Set(String, Value),
}

/// An edit that was refused; the level is unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EditError {
    /// A key's value is out of range or of the wrong type.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The edit needs a fixed layout (the level is randomised).
    #[error("the level has no fixed layout (randomise is on): turn randomise off to place bodies")]
    NoLayout,
    /// No such clutter item.
    #[error("there is no clutter item {0}")]
    NoSuchClutter(usize),
    /// The target has no angle.
    #[error("the target has no angle")]
    TargetHasNoAngle,
    /// Sides outside [1, 400] px, or not finite.
    #[error("clutter sides must lie in [1, 400] px, found {0} × {1}")]
    BadSize(f32, f32),
}

/// Something the editor shows next to the layout: legal, but worth a look.
#[derive(Debug, Clone, PartialEq)]
pub enum Warning {
    /// Two bodies' bounding circles overlap.
    Overlap(Target, Target),
    /// A body's centre is outside the world (saving is refused until it is moved back).
    OutOfBounds(Target),
}

/// The editor's state: the level, its file, undo/redo, and what was last saved.
pub struct Editor {
    level: Level,
    path: Option<PathBuf>,
    undo: Vec<Level>,
    redo: Vec<Level>,
    saved: Option<Level>,
}

/// Snaps `x` to a multiple of `grid`.
pub fn snap(x: f32, grid: f32) -> f32 {
    if grid > 0.0 { (x / grid).round() * grid } else { x }
}

/// Snaps an angle (radians) to a multiple of `step_deg` degrees.
pub fn snap_angle(a: f32, step_deg: f32) -> f32 {
    snap(a.to_degrees(), step_deg).to_radians()
}

/// A level's overlapping bodies and bodies outside the world (what the editor flags).
pub fn warnings(level: &Level) -> Vec<Warning> {
    let mut out: Vec<Warning> = level.layout_overlaps().into_iter().map(|(a, b)| Warning::Overlap(a, b)).collect();
    if let Some(l) = &level.layout {
        let inside = crate::inside_world;
        let mut check = |name: Target, x: f32, y: f32| {
            if !inside(x, y) {
                out.push(Warning::OutOfBounds(name));
            }
        };
        check(Target::Gripper, l.gripper.x, l.gripper.y);
        check(Target::Goal, l.goal.x, l.goal.y);
        check(Target::Target, l.target.x, l.target.y);
        for (i, c) in l.clutter.iter().enumerate() {
            check(Target::Clutter(i), c.x, c.y);
        }
    }
    out
}

impl Editor {
    /// Opens a level file.
    ///
    /// A static level without a layout (`randomise: false`, bodies drawn from `seed`) is
    /// given the layout its seed draws, the one every episode uses, so that its bodies
    /// can be placed; saving writes that layout out.
    pub fn open(path: &Path) -> Result<Editor, LevelError> {
        let level = Self::placeable(Level::load(path)?, path)?;
        Ok(Editor { saved: Some(level.clone()), level, path: Some(path.to_owned()), undo: Vec::new(), redo: Vec::new() })
    }

    /// A new, unsaved level starting from a template (normally `levels/default.ron`).
    pub fn new_from(template: &Path) -> Result<Editor, LevelError> {
        let mut level = Self::placeable(Level::load(template)?, template)?;
        level.name = "untitled".into();
        Ok(Editor { level, path: None, undo: Vec::new(), redo: Vec::new(), saved: None })
    }

    fn placeable(mut level: Level, path: &Path) -> Result<Level, LevelError> {
        if !level.config.randomise && level.layout.is_none() {
            let layout = Self::draw(&level.config, level.config.seed).map_err(|message| LevelError::Write {
                path: path.to_owned(),
                message: format!("cannot draw the layout of seed {}: {message}", level.config.seed),
                cause: None,
            })?;
            level.layout = Some(layout);
        }
        Ok(level)
    }

    /// The level as edited.
    pub fn level(&self) -> &Level {
        &self.level
    }

    /// The file it saves to, if any.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// Whether there are changes since the last save (or the level was never saved).
    pub fn is_dirty(&self) -> bool {
        self.saved.as_ref() != Some(&self.level)
    }

    /// Whether undo / redo have something to do.
    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }
    /// See [`Editor::can_undo`].
    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    fn layout_mut(level: &mut Level) -> Result<&mut Layout, EditError> {
        level.layout.as_mut().ok_or(EditError::NoLayout)
    }

    fn pose_mut(l: &mut Layout, t: Target) -> Result<&mut Pose, EditError> {
        match t {
            Target::Gripper => Ok(&mut l.gripper),
            Target::Goal => Ok(&mut l.goal),
            _ => Err(EditError::TargetHasNoAngle),
        }
    }

    /// Applies an edit; a refused edit leaves the level (and the undo history) unchanged.
    pub fn apply(&mut self, edit: Edit) -> Result<(), EditError> {
        let mut next = self.level.clone();
        match &edit {
            Edit::Move(t, x, y) => {
                let l = Self::layout_mut(&mut next)?;
                match *t {
                    Target::Gripper => (l.gripper.x, l.gripper.y) = (*x, *y),
                    Target::Goal => (l.goal.x, l.goal.y) = (*x, *y),
                    Target::Target => l.target = Point { x: *x, y: *y },
                    Target::Clutter(i) => {
                        let c = l.clutter.get_mut(i).ok_or(EditError::NoSuchClutter(i))?;
                        (c.x, c.y) = (*x, *y);
                    }
                }
            }
            Edit::Rotate(t, a) => {
                let l = Self::layout_mut(&mut next)?;
                match *t {
                    Target::Clutter(i) => l.clutter.get_mut(i).ok_or(EditError::NoSuchClutter(i))?.angle = *a,
                    other => Self::pose_mut(l, other)?.angle = *a,
                }
            }
            Edit::Resize(i, w, h) => {
                if !((1.0..=400.0).contains(w) && (1.0..=400.0).contains(h)) {
                    return Err(EditError::BadSize(*w, *h));
                }
                let l = Self::layout_mut(&mut next)?;
                let c = l.clutter.get_mut(*i).ok_or(EditError::NoSuchClutter(*i))?;
                (c.w, c.h) = (*w, *h);
            }
            Edit::AddClutter(item) => {
                if !((1.0..=400.0).contains(&item.w) && (1.0..=400.0).contains(&item.h)) {
                    return Err(EditError::BadSize(item.w, item.h));
                }
                Self::layout_mut(&mut next)?.clutter.push(*item);
                next.config.clutter_items += 1;
            }
            Edit::DuplicateClutter(i) => {
                let l = Self::layout_mut(&mut next)?;
                let mut c = *l.clutter.get(*i).ok_or(EditError::NoSuchClutter(*i))?;
                c.x += 20.0;
                c.y -= 20.0;
                l.clutter.push(c);
                next.config.clutter_items += 1;
            }
            Edit::DeleteClutter(i) => {
                let l = Self::layout_mut(&mut next)?;
                if *i >= l.clutter.len() {
                    return Err(EditError::NoSuchClutter(*i));
                }
                l.clutter.remove(*i);
                next.config.clutter_items -= 1;
            }
            Edit::Set(key, value) => {
                next.config.set(key, value)?;
                if key == "randomise" {
                    if next.config.randomise {
                        next.layout = None;
                    } else if next.layout.is_none() {
                        next.curriculum = None;
                        next.layout = Some(Self::draw(&next.config, next.config.seed).map_err(|e| ConfigError::new("randomise", e))?);
                    }
                }
                if key == "clutter_items" && next.layout.as_ref().is_some_and(|l| l.clutter.len() != next.config.clutter_items as usize) {
                    return Err(ConfigError::new("clutter_items", "with a fixed layout, add or delete clutter items instead").into());
                }
                next.config.validate()?;
            }
        }
        self.undo.push(std::mem::replace(&mut self.level, next));
        self.redo.clear();
        Ok(())
    }

    /// Undoes the last edit; false when there is none.
    pub fn undo(&mut self) -> bool {
        match self.undo.pop() {
            Some(prev) => {
                self.redo.push(std::mem::replace(&mut self.level, prev));
                true
            }
            None => false,
        }
    }

    /// Redoes the last undone edit; false when there is none.
    pub fn redo(&mut self) -> bool {
        match self.redo.pop() {
            Some(next) => {
                self.undo.push(std::mem::replace(&mut self.level, next));
                true
            }
            None => false,
        }
    }

    fn draw(c: &EnvConfig, seed: u64) -> Result<Layout, String> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        spawn::draw_layout(&mut rng, DrawSpec { clutter: c.clutter_items, sides: spawn::clutter_sides(c.randomise_domain), radius: None })
            .map_err(|e| e.to_string())
    }

    /// What a randomised level draws for an episode seed (the editor's "roll" button).
    pub fn preview(&self, seed: u64) -> Result<Layout, String> {
        match &self.level.layout {
            Some(l) => Ok(l.clone()),
            None => Self::draw(&self.level.config, seed),
        }
    }

    /// Overlapping bodies and bodies outside the world.
    pub fn warnings(&self) -> Vec<Warning> {
        warnings(&self.level)
    }

    /// Saves to the level's file (atomically; refused if the level does not validate).
    pub fn save(&mut self) -> Result<(), LevelError> {
        let path = self.path.clone().ok_or_else(|| LevelError::Write {
            path: PathBuf::from("(untitled)"),
            message: "no file yet: use save as".into(),
            cause: None,
        })?;
        self.save_as(&path)
    }

    /// Saves to `path` (atomically), which becomes the level's file.
    pub fn save_as(&mut self, path: &Path) -> Result<(), LevelError> {
        self.level.save(path)?;
        self.path = Some(path.to_owned());
        self.saved = Some(self.level.clone());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn editor() -> Editor {
        let text = "(name: \"e\", config: (randomise: false, clutter_items: 1), layout: (gripper: (x: 200, y: 200), goal: (x: 400, y: 400), target: (x: 600, y: 600), clutter: [(x: 600, y: 200, w: 40, h: 40)]))";
        let level = Level::parse(text, Path::new("e.ron")).unwrap();
        Editor { saved: Some(level.clone()), level, path: None, undo: Vec::new(), redo: Vec::new() }
    }

    #[test]
    fn edits_undo_and_redo() {
        let mut e = editor();
        assert!(!e.is_dirty());
        e.apply(Edit::Move(Target::Goal, 410.0, 420.0)).unwrap();
        e.apply(Edit::Rotate(Target::Gripper, 1.0)).unwrap();
        e.apply(Edit::DuplicateClutter(0)).unwrap();
        assert_eq!(e.level().config.clutter_items, 2);
        assert!(e.is_dirty());
        assert!(e.undo() && e.undo());
        assert_eq!(e.level().layout.as_ref().unwrap().goal.x, 410.0);
        assert_eq!(e.level().layout.as_ref().unwrap().gripper.angle, 0.0);
        assert!(e.redo());
        assert_eq!(e.level().layout.as_ref().unwrap().gripper.angle, 1.0);
        e.apply(Edit::DeleteClutter(0)).unwrap();
        assert!(!e.redo(), "a new edit clears redo");
        assert!(e.undo() && e.undo() && e.undo());
        assert!(!e.is_dirty(), "back to the saved level");
        assert!(!e.undo());
    }

    #[test]
    fn refused_edits_change_nothing() {
        let mut e = editor();
        assert!(matches!(e.apply(Edit::Set("agent_act_repeat".into(), Value::Int(0))), Err(EditError::Config(_))));
        assert!(matches!(e.apply(Edit::Resize(0, 0.0, 10.0)), Err(EditError::BadSize(..))));
        assert!(matches!(e.apply(Edit::DeleteClutter(5)), Err(EditError::NoSuchClutter(5))));
        assert!(matches!(e.apply(Edit::Rotate(Target::Target, 1.0)), Err(EditError::TargetHasNoAngle)));
        assert!(!e.can_undo() && !e.is_dirty());
    }

    #[test]
    fn randomise_toggles_the_layout_and_rolls_preview() {
        let mut e = editor();
        e.apply(Edit::Set("randomise".into(), Value::Bool(true))).unwrap();
        assert!(e.level().layout.is_none());
        assert!(matches!(e.apply(Edit::Move(Target::Goal, 1.0, 1.0)), Err(EditError::NoLayout)));
        let a = e.preview(1).unwrap();
        assert_eq!(a, e.preview(1).unwrap());
        assert_ne!(a, e.preview(2).unwrap());
        e.apply(Edit::Set("randomise".into(), Value::Bool(false))).unwrap();
        assert_eq!(e.level().layout.as_ref().unwrap().clutter.len(), 1);
        e.level().validate().unwrap();
    }

    #[test]
    fn warnings_and_snapping() {
        let mut e = editor();
        assert!(e.warnings().is_empty());
        e.apply(Edit::Move(Target::Goal, 210.0, 205.0)).unwrap();
        assert!(e.warnings().contains(&Warning::Overlap(Target::Gripper, Target::Goal)));
        e.apply(Edit::Move(Target::Clutter(0), 900.0, 100.0)).unwrap();
        assert!(e.warnings().contains(&Warning::OutOfBounds(Target::Clutter(0))));
        assert_eq!(snap(213.0, 25.0), 225.0);
        assert!((snap_angle(0.4, 15.0) - 30f32.to_radians()).abs() < 1e-6);
    }
}
