//! Levels: a RON file naming a config (the keys of SPEC §7), and optionally a fixed
//! layout and a curriculum (SPEC §6). See `levels/README.md` for the format.
//!
//! A bad level is reported as `FILE:LINE:COL: `key`: problem`.

use crate::config::{ConfigError, EnvConfig, Value};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The format version this build reads and writes.
pub const LEVEL_VERSION: u32 = 1;

/// A position and heading in world coordinates (px, y up; angle in radians, CCW).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// x, px.
    pub x: f32,
    /// y, px (up).
    pub y: f32,
    /// Heading, radians, counter-clockwise from +x.
    #[serde(default)]
    pub angle: f32,
}

/// A point in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Point {
    /// x, px.
    pub x: f32,
    /// y, px (up).
    pub y: f32,
}

/// One clutter item of a fixed layout.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutterItem {
    /// Centre x, px.
    pub x: f32,
    /// Centre y, px.
    pub y: f32,
    /// Rotation, radians.
    #[serde(default)]
    pub angle: f32,
    /// Width (local x side), px.
    pub w: f32,
    /// Height (local y side), px.
    pub h: f32,
    /// Mass; the config's `clutter_mass` when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass: Option<f32>,
}

/// A fixed layout: where everything starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// The gripper's mouth centre and heading.
    pub gripper: Pose,
    /// The goal object's centre and rotation.
    pub goal: Pose,
    /// The target's centre.
    pub target: Point,
    /// The clutter items.
    #[serde(default)]
    pub clutter: Vec<ClutterItem>,
}

/// The curriculum of SPEC §6.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Curriculum {
    /// Initial spawn radius, px (at least 100 so that the bodies fit apart).
    pub start_radius: f32,
    /// Radius growth after every successful episode, px.
    pub growth: f32,
    /// Initial clutter count.
    pub start_clutter: u32,
    /// One more clutter item every this many successes.
    pub clutter_every: u32,
}

/// A level file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Level {
    /// Format version; 1.
    #[serde(default = "default_version")]
    pub version: u32,
    /// Short name (`exp3`), used in reports and model metadata.
    pub name: String,
    /// What the level is for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// The parameters; keys left out take SPEC §7's defaults.
    #[serde(default)]
    pub config: EnvConfig,
    /// A fixed layout (requires `randomise: false`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Layout>,
    /// A curriculum (requires `randomise: true`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<Curriculum>,
}

fn default_version() -> u32 {
    LEVEL_VERSION
}

/// Where in a file a problem is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub col: usize,
}

/// A level that could not be read or is not valid.
#[derive(Debug, thiserror::Error)]
pub enum LevelError {
    /// The file could not be read.
    #[error("{path}: cannot read the level: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        error: std::io::Error,
    },
    /// The RON does not parse, or has an unknown key or a value of the wrong type.
    #[error("{path}:{}:{}: {}{message}", at.line, at.col, key.as_ref().map(|k| format!("`{k}`: ")).unwrap_or_default())]
    Syntax {
        /// The file.
        path: PathBuf,
        /// Where.
        at: Location,
        /// The key being read, where known.
        key: Option<String>,
        /// What the parser said.
        message: String,
    },
    /// A value is out of range, or two parts of the level contradict each other.
    #[error("{path}:{}:{}: `{key}`: {problem}", at.line, at.col)]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Where the key is written (1:1 when the level leaves it out).
        at: Location,
        /// The key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// A `--set KEY=VALUE` override does not parse or does not fit the key, or the
    /// overrides together leave the level invalid.
    #[error("{} with {given}: {problem}", path.display())]
    Override {
        /// The level file.
        path: PathBuf,
        /// The override at fault (`--set k=v`), or all of them when only their combination is.
        given: String,
        /// What is wrong.
        problem: String,
    },
    /// The level could not be written.
    #[error("{path}: cannot write the level: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why (with the cause's words, when there is one).
        message: String,
        /// The error behind it, if one is.
        #[source]
        cause: Option<Box<dyn std::error::Error + Send + Sync>>,
    },
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Byte offset of a 1-based line and column.
fn offset_of(text: &str, at: Location) -> usize {
    let mut off = 0;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        if i + 1 == at.line {
            let col_bytes: usize = line.chars().take(at.col.saturating_sub(1)).map(char::len_utf8).sum();
            return off + col_bytes;
        }
        off += line.len();
    }
    text.len()
}

fn location_of(text: &str, offset: usize) -> Location {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map(|l| l.chars().count()).unwrap_or(0) + 1;
    Location { line, col }
}

/// The byte ranges of `text` that are not inside `//` or `/* */` comments or strings.
fn code_mask(text: &str) -> Vec<bool> {
    let b = text.as_bytes();
    let mut mask = vec![true; b.len()];
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                mask[i] = false;
                i += 1;
            }
        } else if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
            while i < b.len() && !(b[i] == b'*' && b.get(i + 1) == Some(&b'/')) {
                mask[i] = false;
                i += 1;
            }
            for _ in 0..2 {
                if i < b.len() {
                    mask[i] = false;
                    i += 1;
                }
            }
        } else if b[i] == b'"' {
            mask[i] = false;
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    mask[i] = false;
                    i += 1;
                }
                if i < b.len() {
                    mask[i] = false;
                    i += 1;
                }
            }
            if i < b.len() {
                mask[i] = false;
                i += 1;
            }
        } else {
            i += 1;
        }
    }
    mask
}

/// Where `key:` is first written in code (not in a comment), after byte `from`.
pub fn find_key(text: &str, key: &str, from: usize) -> Option<Location> {
    let mask = code_mask(text);
    let mut start = from;
    while let Some(rel) = text.get(start..)?.find(key) {
        let i = start + rel;
        let before_ok = text[..i].chars().next_back().is_none_or(|c| !is_ident(c));
        let rest = &text[i + key.len()..];
        let after_ok = rest.trim_start().starts_with(':') && rest.chars().next().is_none_or(|c| !is_ident(c));
        if before_ok && after_ok && mask.get(i).copied().unwrap_or(false) {
            return Some(location_of(text, i));
        }
        start = i + key.len();
    }
    None
}

/// The key whose value is being read at byte `offset`: the last `ident:` before it.
fn key_before(text: &str, offset: usize) -> Option<String> {
    let mask = code_mask(text);
    // The character at the error is the key's own `:` when the value after it is missing
    // (the file ends there): it belongs to the head, or the previous key would be named.
    let offset = offset.min(text.len());
    let end = text.get(offset..).and_then(|t| t.chars().next()).map_or(offset, |c| offset + c.len_utf8());
    let head = &text[..end];
    let bytes = head.as_bytes();
    let mut i = bytes.len();
    while i > 0 {
        i -= 1;
        if bytes[i] == b':' && mask[i] {
            let mut j = i;
            while j > 0 && (bytes[j - 1] as char).is_whitespace() {
                j -= 1;
            }
            let end = j;
            while j > 0 && is_ident(bytes[j - 1] as char) {
                j -= 1;
            }
            if j < end {
                return Some(head[j..end].to_owned());
            }
        }
    }
    None
}

impl Level {
    /// Reads and validates a level file.
    pub fn load(path: impl AsRef<Path>) -> Result<Level, LevelError> {
        let path = path.as_ref();
        let text = crate::util::read_text_bounded(path, crate::limits::MAX_LEVEL_BYTES).map_err(|error| LevelError::Io { path: path.to_owned(), error })?;
        Level::parse(&text, path)
    }

    /// Parses and validates level text; `path` names it in messages.
    pub fn parse(text: &str, path: &Path) -> Result<Level, LevelError> {
        let opts = ron::Options::default().with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME);
        let level: Level = opts.from_str(text).map_err(|e| {
            let at = Location { line: e.span.start.line.max(1), col: e.span.start.col.max(1) };
            let message = e.code.to_string();
            let key = if message.contains("field named") { None } else { key_before(text, offset_of(text, at)) };
            LevelError::Syntax { path: path.to_owned(), at, key, message }
        })?;
        level.validate().map_err(|e| {
            let config_at = find_key(text, "config", 0).map(|l| offset_of(text, l)).unwrap_or(0);
            let at = find_key(text, &e.key, config_at).or_else(|| find_key(text, &e.key, 0)).unwrap_or(Location { line: 1, col: 1 });
            LevelError::Invalid { path: path.to_owned(), at, key: e.key, problem: e.problem }
        })?;
        Ok(level)
    }

    /// A level from a config alone, with no layout and no curriculum.
    pub fn from_config(name: &str, config: EnvConfig) -> Level {
        Level { version: LEVEL_VERSION, name: name.to_owned(), description: None, config, layout: None, curriculum: None }
    }

    /// Applies `key=value` overrides, then validates the result.
    pub fn with_overrides(mut self, overrides: &[(String, Value)]) -> Result<Level, ConfigError> {
        for (k, v) in overrides {
            self.config.set(k, v)?;
        }
        self.validate()?;
        Ok(self)
    }

    /// Applies `--set KEY=VALUE` overrides as the command line and the Python binding take
    /// them, to a level read from `path`: each is parsed and applied in turn, and an error
    /// names the file and the override at fault, or all of them when only their combination
    /// leaves the level invalid (the file was valid as loaded). No overrides: the level as
    /// it is.
    pub fn with_sets(mut self, path: &Path, sets: &[String]) -> Result<Level, LevelError> {
        let err = |given: String, e: ConfigError| LevelError::Override { path: path.to_owned(), given, problem: e.to_string() };
        for text in sets {
            let (k, v) = crate::config::parse_override(text).map_err(|e| err(format!("--set {text}"), e))?;
            self.config.set(&k, &v).map_err(|e| err(format!("--set {text}"), e))?;
        }
        if !sets.is_empty() {
            let given: Vec<String> = sets.iter().map(|s| format!("--set {s}")).collect();
            self.validate().map_err(|e| err(given.join(" "), e))?;
        }
        Ok(self)
    }

    /// Checks the config's ranges and that the layout and curriculum agree with it.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.version != LEVEL_VERSION {
            return Err(ConfigError::new("version", format!("this build reads level version {LEVEL_VERSION}, found {}", self.version)));
        }
        self.config.validate()?;
        let c = &self.config;
        if let Some(layout) = &self.layout {
            if c.randomise {
                return Err(ConfigError::new("layout", "a fixed layout needs `randomise: false`"));
            }
            if c.randomise_domain {
                return Err(ConfigError::new("layout", "a fixed layout cannot be combined with `randomise_domain: true`"));
            }
            if layout.clutter.len() != c.clutter_items as usize {
                return Err(ConfigError::new(
                    "clutter",
                    format!("the layout has {} clutter items but `clutter_items` is {}", layout.clutter.len(), c.clutter_items),
                ));
            }
            let finite = |key: &str, xs: &[f32]| -> Result<(), ConfigError> {
                if xs.iter().all(|x| x.is_finite()) { Ok(()) } else { Err(ConfigError::new(key, "coordinates must be finite numbers")) }
            };
            let inside = |key: &str, x: f32, y: f32| -> Result<(), ConfigError> {
                if crate::inside_world(x, y) { Ok(()) } else { Err(ConfigError::new(key, format!("({x}, {y}) is outside the world [0, 800]²"))) }
            };
            let g = layout.gripper;
            finite("gripper", &[g.x, g.y, g.angle])?;
            inside("gripper", g.x, g.y)?;
            let o = layout.goal;
            finite("goal", &[o.x, o.y, o.angle])?;
            inside("goal", o.x, o.y)?;
            let t = layout.target;
            finite("target", &[t.x, t.y])?;
            inside("target", t.x, t.y)?;
            for (i, it) in layout.clutter.iter().enumerate() {
                finite("clutter", &[it.x, it.y, it.angle, it.w, it.h])?;
                inside("clutter", it.x, it.y)?;
                if !(1.0..=400.0).contains(&it.w) || !(1.0..=400.0).contains(&it.h) {
                    return Err(ConfigError::new("clutter", format!("item {i}: sides must lie in [1, 400] px, found {} × {}", it.w, it.h)));
                }
                if let Some(m) = it.mass
                    && !(m.is_finite() && m > 0.0 && m <= 1000.0)
                {
                    return Err(ConfigError::new("mass", format!("item {i}: mass must be finite, > 0 and <= 1000, found {m}")));
                }
            }
        }
        if let Some(cur) = &self.curriculum {
            if !c.randomise {
                return Err(ConfigError::new("curriculum", "a curriculum needs `randomise: true`"));
            }
            if !(cur.start_radius.is_finite() && cur.start_radius >= 100.0) {
                return Err(ConfigError::new("start_radius", format!("must be at least 100 px so the bodies fit apart, found {}", cur.start_radius)));
            }
            if !(cur.growth.is_finite() && cur.growth >= 0.0) {
                return Err(ConfigError::new("growth", format!("must be a finite number >= 0, found {}", cur.growth)));
            }
            if cur.start_clutter > c.clutter_items {
                return Err(ConfigError::new("start_clutter", format!("{} is more than `clutter_items` ({})", cur.start_clutter, c.clutter_items)));
            }
            if cur.clutter_every == 0 {
                return Err(ConfigError::new("clutter_every", "must be at least 1"));
            }
        }
        Ok(())
    }

    /// Pairs of layout bodies whose bounding circles overlap (for warnings in `level check`
    /// and the editor), e.g. `(Goal, Clutter(0))`.
    pub fn layout_overlaps(&self) -> Vec<(crate::body::BodyId, crate::body::BodyId)> {
        use crate::body::BodyId;
        let Some(l) = &self.layout else { return Vec::new() };
        let mut circles = vec![
            (BodyId::Gripper, l.gripper.x, l.gripper.y, crate::body::GRIPPER_RADIUS),
            (BodyId::Goal, l.goal.x, l.goal.y, crate::body::GOAL_HALF * std::f32::consts::SQRT_2),
            (BodyId::Target, l.target.x, l.target.y, crate::body::TARGET_RADIUS),
        ];
        for (i, c) in l.clutter.iter().enumerate() {
            circles.push((BodyId::Clutter(i), c.x, c.y, 0.5 * (c.w * c.w + c.h * c.h).sqrt()));
        }
        let mut out = Vec::new();
        for i in 0..circles.len() {
            for j in i + 1..circles.len() {
                let (a, b) = (&circles[i], &circles[j]);
                // The goal is meant to end on the target; starting there is legal but odd.
                if ((a.1 - b.1).powi(2) + (a.2 - b.2).powi(2)).sqrt() < a.3 + b.3 {
                    out.push((a.0, b.0));
                }
            }
        }
        out
    }

    /// The level as RON text, fields in a stable order, that [`Level::parse`] reads back equal.
    pub fn to_ron(&self) -> String {
        let pretty = ron::ser::PrettyConfig::new().depth_limit(4).struct_names(false).indentor("    ".to_owned());
        let body = ron::ser::to_string_pretty(self, pretty).unwrap_or_else(|e| format!("// cannot serialise: {e}"));
        let mut out = String::new();
        if let Some(d) = &self.description {
            for line in d.lines() {
                out.push_str("// ");
                out.push_str(line);
                out.push('\n');
            }
        }
        out.push_str(&body);
        out.push('\n');
        out
    }

    /// Writes the level atomically: a temp file beside `path`, then a rename.
    pub fn save(&self, path: &Path) -> Result<(), LevelError> {
        let text = self.to_ron();
        Level::parse(&text, path).map_err(|e| LevelError::Write {
            path: path.to_owned(),
            message: format!("refusing to write a level that does not read back: {e}"),
            cause: Some(Box::new(e)),
        })?;
        crate::util::write_atomic(path, text.as_bytes()).map_err(|e| LevelError::Write {
            path: path.to_owned(),
            message: e.to_string(),
            cause: Some(Box::new(e)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_missing_at_the_end_names_its_own_key() {
        let text = "(\n    version: 1,\n    name: \"x\",\n    config: (\n        seed: 5,\n        clutter_items:";
        let e = Level::parse(text, Path::new("cut.ron")).unwrap_err().to_string();
        assert!(e.starts_with("cut.ron:6:") && e.contains("`clutter_items`") && !e.contains("`seed`"), "{e}");
    }

    fn parse(s: &str) -> Result<Level, LevelError> {
        Level::parse(s, Path::new("t.ron"))
    }

    #[test]
    fn minimal_level_takes_defaults() {
        let l = parse("(name: \"x\")").unwrap();
        assert_eq!(l.config, EnvConfig::default());
    }

    #[test]
    fn unknown_key_is_named_with_position() {
        let e = parse("(\n  name: \"x\",\n  config: (\n    clutter_itemz: 3,\n  ),\n)").unwrap_err().to_string();
        assert!(e.starts_with("t.ron:4:"), "{e}");
        assert!(e.contains("clutter_itemz"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = parse("(\n  name: \"x\",\n  config: (\n    grayscale: 3,\n  ),\n)").unwrap_err().to_string();
        assert!(e.starts_with("t.ron:4:"), "{e}");
        assert!(e.contains("grayscale"), "{e}");
    }

    #[test]
    fn out_of_range_is_named_with_its_line() {
        let e = parse("(\n  name: \"x\",\n  // agent_act_repeat: 2 in a comment\n  config: (\n    agent_act_repeat: 0,\n  ),\n)").unwrap_err().to_string();
        assert!(e.starts_with("t.ron:5:5: `agent_act_repeat`"), "{e}");
    }

    #[test]
    fn contradictions_are_rejected() {
        let e = parse(
            "(name: \"x\", config: (randomise: true, clutter_items: 0), layout: (gripper: (x: 100, y: 100), goal: (x: 300, y: 300), target: (x: 500, y: 500)))",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`layout`") && e.contains("randomise: false"), "{e}");
        let e = parse("(name: \"x\", config: (randomise: false, clutter_items: 2), layout: (gripper: (x: 100, y: 100), goal: (x: 300, y: 300), target: (x: 500, y: 500)))")
            .unwrap_err()
            .to_string();
        assert!(e.contains("the layout has 0 clutter items but `clutter_items` is 2"), "{e}");
    }

    #[test]
    fn round_trip() {
        let l = parse("(name: \"x\", description: \"two\nlines\", config: (randomise: false, clutter_items: 1), layout: (gripper: (x: 100, y: 100, angle: 0.5), goal: (x: 300, y: 300), target: (x: 500, y: 500), clutter: [(x: 600, y: 200, w: 30, h: 40, mass: 2.0)]))").unwrap();
        let back = parse(&l.to_ron()).unwrap();
        assert_eq!(l, back);
    }
}
