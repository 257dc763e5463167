//! The world as numbers: a read-only [`Snapshot`] of every body (what a privileged policy
//! such as [`crate::policy::expert`] reads) and the documented float32 state vector
//! ([`state_vector`], layout in `levels/README.md` next to the pixel observation's).
//!
//! Both are read from the physics engine after a step or reset, so they agree with
//! [`crate::env::Env::body_states`] by construction.

use crate::config::EnvConfig;
use crate::sim::BodyId;
use crate::sim::{Clutter, GOAL_HALF, GoalObject, Gripper, HalfExtents, Target};
use bevy::prelude::*;
use bevy_rapier2d::prelude::*;

/// A body's recorded state (the `/bge/state` message's entries; [`crate::env::Env::body_states`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BodyState {
    /// Which body (serialised as its name: `gripper`, `goal` or `clutter N`).
    pub name: BodyId,
    /// x, y, angle.
    pub pose: [f32; 3],
    /// vx, vy, angular velocity.
    pub velocity: [f32; 3],
}

/// One body as the physics engine has it now.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Body {
    /// Centre (for the gripper: the mouth's centre), px.
    pub pos: Vec2,
    /// Heading, radians CCW from +x.
    pub angle: f32,
    /// Linear velocity, px/s.
    pub vel: Vec2,
    /// Angular velocity, rad/s.
    pub spin: f32,
    /// Half extents (goal and clutter), px.
    pub half: Vec2,
}

/// Every body of the running episode.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Snapshot {
    /// The gripper.
    pub gripper: Body,
    /// The goal object.
    pub goal: Body,
    /// The target's centre, px.
    pub target: Vec2,
    /// The target's radius, px.
    pub target_radius: f32,
    /// Clutter, by index.
    pub clutter: Vec<Body>,
}

type BodyQueryData = (&'static RapierRigidBodyHandle, Has<Gripper>, Has<GoalObject>, Option<&'static Clutter>, Option<&'static HalfExtents>);

/// The queries a [`Snapshot`] is read with, made once and kept (building a `QueryState`
/// allocates; reading through a kept one does not), with the scratch the clutter is sorted
/// in. [`crate::env::Env`] keeps one, so the state vector after every step costs no
/// allocation once warmed up.
pub struct SnapshotReader {
    sets: QueryState<&'static RapierRigidBodySet>,
    bodies: QueryState<BodyQueryData>,
    target: QueryState<(&'static Transform, &'static Target)>,
    clutter: Vec<(usize, Body)>,
}

impl SnapshotReader {
    /// The reader for a world; `None` before its first episode (the components are not
    /// registered yet).
    pub fn new(world: &World) -> Option<SnapshotReader> {
        Some(SnapshotReader { sets: world.try_query()?, bodies: world.try_query()?, target: world.try_query()?, clutter: Vec::new() })
    }

    /// Reads every body into `out`, reusing its buffers; false (and `out` unspecified)
    /// when the world has no episode.
    pub fn read(&mut self, world: &World, out: &mut Snapshot) -> bool {
        let Some(set) = self.sets.iter(world).next() else { return false };
        self.clutter.clear();
        let mut found = (false, false);
        for (h, g, o, c, half) in self.bodies.iter(world) {
            let Some(b) = set.bodies.get(h.0) else { continue };
            let p = b.translation();
            let v = b.linvel();
            let body = Body {
                pos: Vec2::new(p.x, p.y),
                angle: b.rotation().angle(),
                vel: Vec2::new(v.x, v.y),
                spin: b.angvel(),
                half: half.map(|h| h.0).unwrap_or(Vec2::splat(GOAL_HALF)),
            };
            if g {
                out.gripper = body;
                found.0 = true;
            } else if o {
                out.goal = body;
                found.1 = true;
            } else if let Some(c) = c {
                self.clutter.push((c.index, body));
            }
        }
        if !(found.0 && found.1) {
            return false;
        }
        let Some((t, tg)) = self.target.iter(world).next() else { return false };
        out.target = t.translation.truncate();
        out.target_radius = tg.radius;
        self.clutter.sort_unstable_by_key(|(i, _)| *i);
        out.clutter.clear();
        out.clutter.extend(self.clutter.iter().map(|(_, b)| *b));
        true
    }
}

/// Reads the snapshot from an environment's world; `None` before the first reset. (Builds
/// its queries each call: [`SnapshotReader`] keeps them.)
pub fn snapshot(world: &World) -> Option<Snapshot> {
    let mut s = Snapshot::default();
    SnapshotReader::new(world)?.read(world, &mut s).then_some(s)
}

/// `v` (a world vector) in the frame of a body whose heading is `angle` (+x the heading).
pub fn to_frame(angle: f32, v: Vec2) -> Vec2 {
    let (sin, cos) = angle.sin_cos();
    Vec2::new(cos * v.x + sin * v.y, -sin * v.x + cos * v.y)
}

/// Length scale of the state vector's positions and sizes: half the view, px.
pub const POS_SCALE: f32 = 400.0;

/// A named stretch of the state vector: `len` values from `start` (an index into the head,
/// or, in [`SLOT_LAYOUT`], an offset into each clutter slot). The one table of the layout:
/// [`state_vector`] writes it, the Python binding exports it (`bge.state_layout`), and a test
/// checks the doc tables (here and in `levels/README.md`) against it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub start: usize,
    pub len: usize,
}

const fn f(name: &'static str, start: usize, len: usize) -> Field {
    Field { name, start, len }
}

/// The fields before the clutter slots, in order (see [`state_vector`]'s table).
pub const HEAD_LAYOUT: [Field; 12] = [
    f("gripper_velocity", 0, 2),
    f("gripper_spin", 2, 1),
    f("gripper_position", 3, 2),
    f("gripper_heading", 5, 2),
    f("goal_position", 7, 2),
    f("goal_angle", 9, 2),
    f("goal_velocity", 11, 2),
    f("goal_in_view", 13, 1),
    f("target_position", 14, 2),
    f("target_in_view", 16, 1),
    f("goal_world", 17, 2),
    f("target_world", 19, 2),
];

/// The fields of one clutter slot, in order (offsets into the slot).
pub const SLOT_LAYOUT: [Field; 7] =
    [f("present", 0, 1), f("position", 1, 2), f("angle", 3, 2), f("half_size", 5, 2), f("in_view", 7, 1), f("velocity", 8, 2), f("world", 10, 2)];

const fn layout_len(fields: &[Field]) -> usize {
    let last = fields[fields.len() - 1];
    last.start + last.len
}

/// Values per clutter slot: mask, x, y, cos, sin, half width, half height, in view,
/// velocity x, y, world x, y.
pub const CLUTTER_FIELDS: usize = layout_len(&SLOT_LAYOUT);
/// Values before the clutter slots (see [`state_vector`]).
pub const HEAD_FIELDS: usize = layout_len(&HEAD_LAYOUT);

/// The index column of the state vector's doc table (`levels/README.md` and
/// [`state_vector`]'s), derived from [`HEAD_LAYOUT`] and [`SLOT_LAYOUT`]: one entry per head
/// field (`"0, 1"`, `"2"`, …) and the clutter slot's row (`"21 + 12k …"`).
pub fn doc_index_column() -> Vec<String> {
    let mut out: Vec<String> = HEAD_LAYOUT.iter().map(|f| (f.start..f.start + f.len).map(|i| i.to_string()).collect::<Vec<_>>().join(", ")).collect();
    out.push(format!("{HEAD_FIELDS} + {CLUTTER_FIELDS}k"));
    out
}

/// Length of the state vector for a config: [`HEAD_FIELDS`] + [`CLUTTER_FIELDS`] per
/// possible clutter item (`clutter_items` slots).
pub fn state_len(c: &EnvConfig) -> usize {
    HEAD_FIELDS + CLUTTER_FIELDS * c.clutter_items as usize
}

/// Whether a point at `rel` (gripper frame, px) is inside the agent's view: the 800 px
/// square around the gripper (agent-centric view), or the world (fixed view).
fn in_view(c: &EnvConfig, rel: Vec2, world: Vec2) -> f32 {
    let half = crate::WORLD_SIZE / 2.0;
    let inside = if c.transpose { rel.x.abs() <= half && rel.y.abs() <= half } else { crate::inside_world(world.x, world.y) };
    if inside { 1.0 } else { 0.0 }
}

/// Writes the state vector of `s` into `out` (length [`state_len`]). Every position is in
/// the gripper's frame (+x its heading, +y its left) divided by [`POS_SCALE`]; velocities by
/// `agent_speed`; angles relative to the gripper's heading as cos and sin:
///
/// | index | value |
/// |---|---|
/// | 0, 1 | gripper velocity (x, y), gripper frame, / `agent_speed` |
/// | 2 | gripper spin / `agent_ang_speed` |
/// | 3, 4 | gripper position in the world, / 800 (0..1) |
/// | 5, 6 | gripper heading, world frame: cos, sin |
/// | 7, 8 | goal position, gripper frame, / 400 |
/// | 9, 10 | goal angle relative to the heading: cos, sin |
/// | 11, 12 | goal velocity, gripper frame, / `agent_speed` |
/// | 13 | goal in view (1 or 0) |
/// | 14, 15 | target position, gripper frame, / 400 |
/// | 16 | target in view |
/// | 17, 18 | goal position in the world, / 800 (0..1) |
/// | 19, 20 | target position in the world, / 800 (0..1) |
/// | 21 + 12k … | clutter slot k: present (1/0), x, y (/ 400), cos, sin, half width, half height (/ 400), in view, velocity x, y (gripper frame, / `agent_speed`), position in the world x, y (/ 800); all 0 when absent |
///
/// The world positions and the clutter's velocities make the edges (what a failure is
/// about) and a pushed item's slide readable without rotating the relative positions back.
pub fn state_vector(c: &EnvConfig, s: &Snapshot, out: &mut [f32]) {
    out.fill(0.0);
    let g = &s.gripper;
    let (sin, cos) = g.angle.sin_cos();
    let to_local = |v: Vec2| to_frame(g.angle, v);
    let speed = if c.agent_speed > 0.0 { c.agent_speed } else { 1.0 };
    let ang = if c.agent_ang_speed > 0.0 { c.agent_ang_speed } else { 1.0 };
    let gv = to_local(g.vel) / speed;
    let head = [gv.x, gv.y, g.spin / ang, g.pos.x / crate::WORLD_SIZE, g.pos.y / crate::WORLD_SIZE, cos, sin];
    out[..7].copy_from_slice(&head);
    let rel_goal = to_local(s.goal.pos - g.pos);
    let da = s.goal.angle - g.angle;
    let goal_v = to_local(s.goal.vel) / speed;
    let goal = [rel_goal.x / POS_SCALE, rel_goal.y / POS_SCALE, da.cos(), da.sin(), goal_v.x, goal_v.y, in_view(c, rel_goal, s.goal.pos)];
    out[7..14].copy_from_slice(&goal);
    let rel_t = to_local(s.target - g.pos);
    out[14..17].copy_from_slice(&[rel_t.x / POS_SCALE, rel_t.y / POS_SCALE, in_view(c, rel_t, s.target)]);
    let w = crate::WORLD_SIZE;
    out[17..HEAD_FIELDS].copy_from_slice(&[s.goal.pos.x / w, s.goal.pos.y / w, s.target.x / w, s.target.y / w]);
    let slots = c.clutter_items as usize;
    for (k, b) in s.clutter.iter().take(slots).enumerate() {
        let rel = to_local(b.pos - g.pos);
        let da = b.angle - g.angle;
        let v = to_local(b.vel) / speed;
        let o = HEAD_FIELDS + CLUTTER_FIELDS * k;
        out[o..o + CLUTTER_FIELDS].copy_from_slice(&[
            1.0,
            rel.x / POS_SCALE,
            rel.y / POS_SCALE,
            da.cos(),
            da.sin(),
            b.half.x / POS_SCALE,
            b.half.y / POS_SCALE,
            in_view(c, rel, b.pos),
            v.x,
            v.y,
            b.pos.x / w,
            b.pos.y / w,
        ]);
    }
}

/// Values per body in a flat snapshot: x, y, angle, vx, vy, spin, half width, half height.
const BODY_FIELDS: usize = 8;

/// Length of a flat snapshot ([`Snapshot::write_flat`]) for a config: gripper and goal
/// ([`BODY_FIELDS`] each), the target (x, y, radius), the friction coefficient, then per
/// clutter slot a presence flag and its body.
pub fn flat_len(c: &EnvConfig) -> usize {
    2 * BODY_FIELDS + 4 + (1 + BODY_FIELDS) * c.clutter_items as usize
}

/// Why a flat snapshot cannot be restored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FlatError {
    /// The row has the wrong length for the level's clutter slots.
    #[error("a snapshot of this level has {expected} values, found {found}")]
    Length { expected: usize, found: usize },
    /// A value is not finite, or a body lies outside the world, or a size or friction is
    /// out of its range.
    #[error("value {index} ({what}) is {value}, which no episode of this level can have")]
    Value { index: usize, what: &'static str, value: f32 },
}

impl Snapshot {
    /// Writes the snapshot and the episode's friction coefficient as one flat row of
    /// [`flat_len`] values (what a demonstration stores to start episodes from later;
    /// [`Snapshot::from_flat`] reads it back exactly).
    pub fn write_flat(&self, friction_coeff: f32, out: &mut [f32]) {
        out.fill(0.0);
        let body = |b: &Body, o: &mut [f32]| {
            o[..BODY_FIELDS].copy_from_slice(&[b.pos.x, b.pos.y, b.angle, b.vel.x, b.vel.y, b.spin, b.half.x, b.half.y]);
        };
        body(&self.gripper, &mut out[..BODY_FIELDS]);
        body(&self.goal, &mut out[BODY_FIELDS..2 * BODY_FIELDS]);
        let o = 2 * BODY_FIELDS;
        out[o..o + 4].copy_from_slice(&[self.target.x, self.target.y, self.target_radius, friction_coeff]);
        for (k, b) in self.clutter.iter().enumerate() {
            let o = 2 * BODY_FIELDS + 4 + (1 + BODY_FIELDS) * k;
            if o + 1 + BODY_FIELDS > out.len() {
                break;
            }
            out[o] = 1.0;
            body(b, &mut out[o + 1..o + 1 + BODY_FIELDS]);
        }
    }

    /// Reads a row written by [`Snapshot::write_flat`] for a level with `clutter_items`
    /// slots: the snapshot and the friction coefficient. Every value is checked (finite,
    /// bodies inside the world, sizes and friction in range), so a hostile row is refused
    /// rather than handed to the physics engine.
    pub fn from_flat(flat: &[f32], clutter_items: u32) -> Result<(Snapshot, f32), FlatError> {
        let slots = clutter_items as usize;
        let expected = 2 * BODY_FIELDS + 4 + (1 + BODY_FIELDS) * slots;
        if flat.len() != expected {
            return Err(FlatError::Length { expected, found: flat.len() });
        }
        const NAMES: [&str; BODY_FIELDS] = ["x", "y", "angle", "vx", "vy", "spin", "half width", "half height"];
        let check = |index: usize, what: &'static str, ok: bool| -> Result<(), FlatError> {
            if ok && flat[index].is_finite() { Ok(()) } else { Err(FlatError::Value { index, what, value: flat[index] }) }
        };
        let body = |o: usize, sized: bool| -> Result<Body, FlatError> {
            for (j, what) in NAMES.iter().enumerate() {
                let v = flat[o + j];
                let ok = match j {
                    0 | 1 => (0.0..=crate::WORLD_SIZE).contains(&v),
                    2 => v.abs() <= 4.0 * std::f32::consts::PI,
                    3 | 4 => v.abs() <= 1.0e5,
                    5 => v.abs() <= 1.0e3,
                    _ => !sized || (0.5..=crate::WORLD_SIZE / 2.0).contains(&v),
                };
                check(o + j, what, ok)?;
            }
            let f = &flat[o..o + BODY_FIELDS];
            Ok(Body { pos: Vec2::new(f[0], f[1]), angle: f[2], vel: Vec2::new(f[3], f[4]), spin: f[5], half: Vec2::new(f[6], f[7]) })
        };
        let gripper = body(0, false)?;
        let goal = body(BODY_FIELDS, true)?;
        let o = 2 * BODY_FIELDS;
        check(o, "target x", (0.0..=crate::WORLD_SIZE).contains(&flat[o]))?;
        check(o + 1, "target y", (0.0..=crate::WORLD_SIZE).contains(&flat[o + 1]))?;
        check(o + 2, "target radius", (0.5..=crate::WORLD_SIZE / 2.0).contains(&flat[o + 2]))?;
        check(o + 3, "friction", (0.0..=10.0).contains(&flat[o + 3]))?;
        let mut clutter = Vec::new();
        for k in 0..slots {
            let o = 2 * BODY_FIELDS + 4 + (1 + BODY_FIELDS) * k;
            check(o, "clutter present", flat[o] == 0.0 || flat[o] == 1.0)?;
            if flat[o] == 1.0 {
                if clutter.len() != k {
                    return Err(FlatError::Value { index: o, what: "clutter present (after an absent slot)", value: flat[o] });
                }
                clutter.push(body(o + 1, true)?);
            }
        }
        let s = Snapshot { gripper, goal, target: Vec2::new(flat[o], flat[o + 1]), target_radius: flat[o + 2], clutter };
        Ok((s, flat[o + 3]))
    }
}
