//! Drawing a layout (SPEC §2, §6) and spawning an episode's entities.

use super::*;
use crate::level::{ClutterItem, Point, Pose};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f32::consts::TAU;

/// A layout could not be drawn (the bodies did not fit apart).
#[derive(Debug, Clone, thiserror::Error)]
#[error("could not place the {what} apart from the other bodies after {tries} tries")]
pub struct SpawnError {
    /// The body that did not fit.
    pub what: String,
    /// How many layouts were tried.
    pub tries: u32,
}

const TRIES_PER_BODY: u32 = 2000;
const LAYOUT_TRIES: u32 = 200;

/// Side range of randomly drawn clutter, px.
pub fn clutter_sides(domain: bool) -> (f32, f32) {
    if domain { (15.0, 80.0) } else { (20.0, 80.0) }
}

struct Placed {
    circles: Vec<(Vec2, f32)>,
}

impl Placed {
    fn fits(&self, p: Vec2, r: f32) -> bool {
        self.circles.iter().all(|(q, s)| p.distance(*q) >= r + s + SPAWN_GAP)
    }
}

fn uniform_point(rng: &mut ChaCha8Rng) -> Vec2 {
    Vec2::new(rng.random_range(SPAWN_MIN..=SPAWN_MAX), rng.random_range(SPAWN_MIN..=SPAWN_MAX))
}

/// A point uniform in the disc of radius `r` about `c`, within the spawn square.
fn point_near(rng: &mut ChaCha8Rng, c: Vec2, r: f32) -> Option<Vec2> {
    let rho = r * rng.random::<f32>().sqrt();
    let phi = rng.random::<f32>() * TAU;
    let p = c + Vec2::new(phi.cos(), phi.sin()) * rho;
    ((SPAWN_MIN..=SPAWN_MAX).contains(&p.x) && (SPAWN_MIN..=SPAWN_MAX).contains(&p.y)).then_some(p)
}

/// What a random layout is drawn under.
#[derive(Debug, Clone, Copy)]
pub struct DrawSpec {
    /// Clutter count.
    pub clutter: u32,
    /// Clutter side range, px.
    pub sides: (f32, f32),
    /// Curriculum radius: goal within it of the target, both within it of the gripper.
    pub radius: Option<f32>,
}

/// Draws a layout: gripper, goal, target, clutter in that order, rejecting overlaps of
/// bounding circles (5 px gap); under a curriculum the goal and target stay near.
pub fn draw_layout(rng: &mut ChaCha8Rng, spec: DrawSpec) -> Result<Layout, SpawnError> {
    let goal_r = GOAL_HALF * std::f32::consts::SQRT_2;
    for _ in 0..LAYOUT_TRIES {
        if let Some(l) = try_layout(rng, spec, goal_r) {
            return Ok(l);
        }
    }
    Err(SpawnError { what: "layout".into(), tries: LAYOUT_TRIES })
}

fn try_layout(rng: &mut ChaCha8Rng, spec: DrawSpec, goal_r: f32) -> Option<Layout> {
    let mut placed = Placed { circles: Vec::new() };
    let g = uniform_point(rng);
    let g_angle = rng.random::<f32>() * TAU;
    placed.circles.push((g, GRIPPER_RADIUS));

    let near = |rng: &mut ChaCha8Rng, anchor: Vec2| match spec.radius {
        Some(r) if r < FULL_RADIUS => point_near(rng, anchor, r),
        _ => Some(uniform_point(rng)),
    };
    // The goal comes before the target in the spawn order, but under a curriculum its
    // constraint involves the target: draw the target's spot first, then keep the order
    // of bodies in the layout as SPEC §2 gives it.
    let mut goal = None;
    let mut target = None;
    for _ in 0..TRIES_PER_BODY {
        let Some(t) = near(rng, g) else { continue };
        if !placed.fits(t, TARGET_RADIUS) {
            continue;
        }
        let mut found = None;
        for _ in 0..64 {
            let Some(o) = near(rng, t) else { continue };
            let ok_r = spec.radius.is_none_or(|r| o.distance(g) <= r);
            if ok_r && placed.fits(o, goal_r) && o.distance(t) >= goal_r + TARGET_RADIUS + SPAWN_GAP {
                found = Some(o);
                break;
            }
        }
        if let Some(o) = found {
            goal = Some(o);
            target = Some(t);
            break;
        }
    }
    let (o, t) = (goal?, target?);
    let o_angle = rng.random::<f32>() * TAU;
    placed.circles.push((o, goal_r));
    placed.circles.push((t, TARGET_RADIUS));

    let mut clutter = Vec::with_capacity(spec.clutter as usize);
    for _ in 0..spec.clutter {
        let w = rng.random_range(spec.sides.0..=spec.sides.1);
        let h = rng.random_range(spec.sides.0..=spec.sides.1);
        let r = 0.5 * (w * w + h * h).sqrt();
        let mut ok = None;
        for _ in 0..TRIES_PER_BODY {
            let p = uniform_point(rng);
            if placed.fits(p, r) {
                ok = Some(p);
                break;
            }
        }
        let p = ok?;
        let angle = rng.random::<f32>() * TAU;
        placed.circles.push((p, r));
        clutter.push(ClutterItem { x: p.x, y: p.y, angle, w, h, mass: None });
    }
    Some(Layout { gripper: Pose { x: g.x, y: g.y, angle: g_angle }, goal: Pose { x: o.x, y: o.y, angle: o_angle }, target: Point { x: t.x, y: t.y }, clutter })
}

/// Draws the per-episode domain: colours, friction, clutter count (SPEC §6).
pub fn draw_domain(rng: &mut ChaCha8Rng, clutter_items: u32) -> (EpisodeParams, u32) {
    let mut colour = || [rng.random::<u8>(), rng.random::<u8>(), rng.random::<u8>()];
    let palette =
        Palette { background: colour(), target: colour(), goal: colour(), clutter: colour(), gripper: colour(), border: colour(), out_of_world: colour() };
    let friction_coeff = rng.random_range(0.1..=0.4);
    let clutter = if clutter_items == 0 { 0 } else { rng.random_range(1..=clutter_items) };
    (EpisodeParams { friction_coeff, palette }, clutter)
}

fn transform(x: f32, y: f32, angle: f32) -> Transform {
    Transform::from_xyz(x, y, 0.0).with_rotation(Quat::from_rotation_z(angle))
}

/// The gripper: a kinematic U of three cuboids, named.
pub fn gripper(pose: Pose) -> impl Bundle {
    let parts = GRIPPER_PARTS.iter().map(|&(x, y, hx, hy)| (Vec2::new(x, y), 0.0, Collider::cuboid(hx, hy))).collect();
    (
        Name::new(BodyId::Gripper.to_string()),
        Gripper,
        EpisodeEntity,
        RigidBody::KinematicVelocityBased,
        Collider::compound(parts),
        Velocity::zero(),
        Friction::coefficient(CONTACT_FRICTION),
        Restitution::coefficient(0.0),
        transform(pose.x, pose.y, pose.angle),
    )
}

fn dynamic_box(half: Vec2, mass: f32) -> impl Bundle {
    (
        EpisodeEntity,
        RigidBody::Dynamic,
        Collider::cuboid(half.x, half.y),
        ColliderMassProperties::Mass(mass),
        Friction::coefficient(CONTACT_FRICTION),
        Restitution::coefficient(0.0),
        Velocity::zero(),
        Sleeping::disabled(),
        HalfExtents(half),
        GroundFriction { radius_of_gyration: ((half.x * half.x + half.y * half.y) / 3.0).sqrt() },
    )
}

/// The goal object: a dynamic 40 × 40 square, named.
pub fn goal_object(pose: Pose, mass: f32) -> impl Bundle {
    (Name::new(BodyId::Goal.to_string()), GoalObject, dynamic_box(Vec2::splat(GOAL_HALF), mass), transform(pose.x, pose.y, pose.angle))
}

/// The target disc (no collider), named.
pub fn target(p: Point) -> impl Bundle {
    (Name::new(BodyId::Target.to_string()), Target { radius: TARGET_RADIUS }, EpisodeEntity, transform(p.x, p.y, 0.0))
}

/// A clutter rectangle, named `clutter N`.
pub fn clutter(index: usize, item: &ClutterItem, default_mass: f32) -> impl Bundle {
    (
        Name::new(BodyId::Clutter(index).to_string()),
        Clutter { index },
        dynamic_box(Vec2::new(item.w, item.h) * 0.5, item.mass.unwrap_or(default_mass)),
        transform(item.x, item.y, item.angle),
    )
}

/// The entities of one episode, as [`spawn_episode`] made them.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntities {
    /// The rapier context (its simulation, body, collider and joint sets).
    pub context: Entity,
    /// The bodies in [`BodyId`] order: gripper, goal, then clutter by index.
    pub bodies: Vec<Entity>,
    /// The target disc.
    pub target: Entity,
}

/// Replaces the episode: despawns the previous one's entities and physics context,
/// then spawns a fresh context and the layout's bodies, each synced into rapier before the
/// next is spawned (so their handles follow the spawn order whatever the world's history).
pub fn spawn_episode(world: &mut World, layout: &Layout, mass: f32, params: EpisodeParams) -> EpisodeEntities {
    let old: Vec<Entity> = world.query_filtered::<Entity, With<EpisodeEntity>>().iter(world).collect();
    for e in old {
        world.despawn(e);
    }
    // Messages that name the old episode's entities must not reach the new one's systems
    // (each schedule's readers keep their own cursors); clearing here also bounds them,
    // since nothing else ever drains them.
    world.resource_mut::<Messages<MassModifiedEvent>>().clear();
    world.resource_mut::<Messages<CollisionEvent>>().clear();
    world.resource_mut::<Messages<ContactForceEvent>>().clear();
    // The despawns' removed-component records live until the world's trackers are
    // cleared, which `App::update` does every frame and nothing here did: about 3.6 KB per
    // reset, for ever. Clearing here keeps one episode's worth (systems that read removals
    // still see this reset's during its no-ops).
    world.clear_trackers();
    let mut sim = RapierContextSimulation::default();
    sim.integration_parameters.dt = DT;
    sim.integration_parameters.length_unit = 100.0;
    let mut rapier_config = RapierConfiguration::new(100.0);
    rapier_config.gravity = Vec2::ZERO;
    // Canonical physics: bevy_rapier creates a body's handles (and marks its collider for
    // the broad phase) when its backend sync runs, in the order its queries meet the
    // entities, which is the order of their archetypes and so depends on the world's
    // history (a resource more or less, the episodes before). Syncing after each body
    // makes the handles, and everything rapier orders by them, follow the spawn order:
    // gripper, goal, clutter by index, in the clean physics world of this context.
    world.insert_resource(PendingAction(None));
    let context = world.spawn((Name::new("rapier context"), EpisodeEntity, sim, rapier_config, DefaultRapierContext)).id();
    world.run_schedule(StepStart);
    let mut bodies = Vec::with_capacity(2 + layout.clutter.len());
    bodies.push(world.spawn(gripper(layout.gripper)).id());
    world.run_schedule(StepStart);
    bodies.push(world.spawn(goal_object(layout.goal, mass)).id());
    world.run_schedule(StepStart);
    let target = world.spawn(target(layout.target)).id();
    for (i, item) in layout.clutter.iter().enumerate() {
        bodies.push(world.spawn(clutter(i, item, mass)).id());
        world.run_schedule(StepStart);
    }
    world.insert_resource(params);
    EpisodeEntities { context, bodies, target }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn layouts_keep_their_gaps() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..50 {
            let l = draw_layout(&mut rng, DrawSpec { clutter: 10, sides: (20.0, 80.0), radius: None }).unwrap();
            assert_eq!(l.clutter.len(), 10);
            let lvl = crate::level::Level {
                config: crate::config::EnvConfig { randomise: false, clutter_items: 10, ..Default::default() },
                layout: Some(l),
                ..crate::level::Level::from_config("t", Default::default())
            };
            assert!(lvl.layout_overlaps().is_empty());
        }
    }

    #[test]
    fn curriculum_keeps_things_near() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..50 {
            let l = draw_layout(&mut rng, DrawSpec { clutter: 3, sides: (20.0, 80.0), radius: Some(120.0) }).unwrap();
            let g = Vec2::new(l.gripper.x, l.gripper.y);
            let o = Vec2::new(l.goal.x, l.goal.y);
            let t = Vec2::new(l.target.x, l.target.y);
            assert!(o.distance(t) <= 120.0 && o.distance(g) <= 120.0 && t.distance(g) <= 120.0);
        }
    }
}
