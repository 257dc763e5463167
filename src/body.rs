//! The bodies of the scene, by identity, and their sizes: what the level, the simulation,
//! the recorder and the editor all name and measure (a module of its own below `level` and
//! `sim`, so that neither imports the other for it).

use serde::{Deserialize, Serialize};

/// Radius of the gripper's bounding circle (its palm corners at (−30, ±40)).
pub const GRIPPER_RADIUS: f32 = 50.0;
/// Half side of the goal object's square.
pub const GOAL_HALF: f32 = 20.0;
/// The target's radius.
pub const TARGET_RADIUS: f32 = 30.0;

/// A body of the scene, by identity: what spawning names its entity, what the outcome
/// says left the world, what the editor selects and what a recording calls it. Its text
/// (`gripper`, `goal`, `target`, `clutter N`; [`Display`](std::fmt::Display) and
/// [`FromStr`](std::str::FromStr)) is also its serde form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum BodyId {
    /// The gripper.
    Gripper,
    /// The goal object.
    Goal,
    /// The target disc (a sensor: it never leaves the world).
    Target,
    /// Clutter item `n`.
    Clutter(usize),
}

impl std::fmt::Display for BodyId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BodyId::Gripper => write!(f, "gripper"),
            BodyId::Goal => write!(f, "goal"),
            BodyId::Target => write!(f, "target"),
            BodyId::Clutter(i) => write!(f, "clutter {i}"),
        }
    }
}

impl std::str::FromStr for BodyId {
    type Err = String;

    /// The names [`Display`](std::fmt::Display) writes: `gripper`, `goal`, `target`, `clutter N`.
    fn from_str(s: &str) -> Result<BodyId, String> {
        match s {
            "gripper" => Ok(BodyId::Gripper),
            "goal" => Ok(BodyId::Goal),
            "target" => Ok(BodyId::Target),
            other => other.strip_prefix("clutter ").and_then(|n| n.parse().ok()).map(BodyId::Clutter).ok_or_else(|| format!("{other:?} names no body")),
        }
    }
}

impl Serialize for BodyId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for BodyId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<BodyId, D::Error> {
        let text = std::borrow::Cow::<str>::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}
