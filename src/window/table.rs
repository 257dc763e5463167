//! The table drawn by Bevy: one entity per part of the scene (background, target, clutter,
//! goal, the gripper's three parts, the border), kept in step with the [`TableScene`]
//! resource. The replay tool, the live window and the editor only set that resource.
//!
//! World coordinates are the simulator's pixels (y up, origin bottom-left), so a body's
//! pose goes straight into its `Transform`. Parts are unit meshes scaled by their size,
//! drawn in SPEC §4's order by their z.

use crate::WORLD_SIZE;
use crate::level::Layout;
use crate::observe::{Scene, SceneBox};
use crate::sim::{GOAL_HALF, GRIPPER_PARTS, Palette, TARGET_RADIUS, gripper_parts_at};
use bevy::camera::ScalingMode;
use bevy::camera::Viewport;
use bevy::prelude::*;

/// What the table shows this frame.
#[derive(Resource, Default)]
pub struct TableScene {
    /// The scene (nothing is drawn while it is `None`).
    pub scene: Option<Scene>,
    /// Follow the gripper, its heading up (the agent-centric view), instead of the fixed
    /// world frame.
    pub agent_view: bool,
}

/// The camera that draws the table.
#[derive(Component)]
pub struct WorldCamera;

#[derive(Component, Clone, Copy, PartialEq, Eq, Debug)]
enum Part {
    Background,
    Target,
    Goal,
    Clutter(usize),
    Gripper(usize),
    Border(usize),
}

impl Part {
    /// Draw order (SPEC §4): background, target, clutter, goal, gripper, border.
    fn z(self) -> f32 {
        match self {
            Part::Background => 0.0,
            Part::Target => 1.0,
            Part::Clutter(i) => 2.0 + i as f32 * 0.01,
            Part::Goal => 3.0,
            Part::Gripper(_) => 4.0,
            Part::Border(_) => 5.0,
        }
    }
}

#[derive(Resource)]
struct TableAssets {
    square: Handle<Mesh>,
    disc: Handle<Mesh>,
}

/// The margin around the world that the camera keeps in view, in world px.
pub const MARGIN: f32 = 20.0;

/// Adds the table: camera, parts, and the system that keeps them in step.
pub fn plugin(app: &mut App) {
    app.init_resource::<TableScene>().add_systems(Startup, setup).add_systems(PostUpdate, (sync_parts, follow_camera).before(TransformSystems::Propagate));
}

fn setup(mut commands: Commands, mut meshes: ResMut<Assets<Mesh>>) {
    commands.spawn((
        WorldCamera,
        Camera2d,
        Projection::Orthographic(OrthographicProjection {
            scaling_mode: ScalingMode::AutoMin { min_width: WORLD_SIZE + 2.0 * MARGIN, min_height: WORLD_SIZE + 2.0 * MARGIN },
            ..OrthographicProjection::default_2d()
        }),
        Transform::from_xyz(WORLD_SIZE / 2.0, WORLD_SIZE / 2.0, 100.0),
    ));
    commands.insert_resource(TableAssets { square: meshes.add(Rectangle::new(1.0, 1.0)), disc: meshes.add(Circle::new(1.0)) });
}

fn colour(c: [u8; 3]) -> Color {
    Color::srgb_u8(c[0], c[1], c[2])
}

fn palette_colour(p: &Palette, part: Part) -> [u8; 3] {
    match part {
        Part::Background => p.background,
        Part::Target => p.target,
        Part::Goal => p.goal,
        Part::Clutter(_) => p.clutter,
        Part::Gripper(_) => p.gripper,
        Part::Border(_) => p.border,
    }
}

fn box_transform(b: &SceneBox, z: f32) -> Transform {
    Transform {
        translation: Vec3::new(b.pose[0], b.pose[1], z),
        rotation: Quat::from_rotation_z(b.pose[2]),
        scale: Vec3::new(2.0 * b.half[0], 2.0 * b.half[1], 1.0),
    }
}

/// Where and how large each part is.
fn part_transform(scene: &Scene, part: Part) -> Option<Transform> {
    let z = part.z();
    let w = WORLD_SIZE;
    let s = 4.0; // the border line's width
    Some(match part {
        Part::Background => box_transform(&SceneBox { pose: [w / 2.0, w / 2.0, 0.0], half: [w / 2.0, w / 2.0] }, z),
        Part::Target => Transform {
            translation: Vec3::new(scene.target[0], scene.target[1], z),
            scale: Vec3::new(scene.target_radius, scene.target_radius, 1.0),
            ..default()
        },
        Part::Goal => box_transform(&scene.goal, z),
        Part::Clutter(i) => box_transform(scene.clutter.get(i)?, z),
        Part::Gripper(i) => {
            let (pose, half) = *gripper_parts_at(scene.gripper).get(i)?;
            box_transform(&SceneBox { pose, half }, z)
        }
        Part::Border(i) => {
            let (x, y, hx, hy) = match i {
                0 => (w / 2.0, s / 2.0, w / 2.0, s / 2.0),
                1 => (w / 2.0, w - s / 2.0, w / 2.0, s / 2.0),
                2 => (s / 2.0, w / 2.0, s / 2.0, w / 2.0),
                _ => (w - s / 2.0, w / 2.0, s / 2.0, w / 2.0),
            };
            box_transform(&SceneBox { pose: [x, y, 0.0], half: [hx, hy] }, z)
        }
    })
}

/// Spawns the parts the scene needs (clutter entities are pooled), moves them, and
/// recolours them when the palette changes.
fn sync_parts(
    mut commands: Commands,
    table: Res<TableScene>,
    assets: Res<TableAssets>,
    mut materials: ResMut<Assets<ColorMaterial>>,
    mut parts: Query<(&Part, &mut Transform, &mut Visibility, &MeshMaterial2d<ColorMaterial>)>,
    mut spawned: Local<usize>,
) {
    let Some(scene) = &table.scene else {
        for (_, _, mut vis, _) in &mut parts {
            *vis = Visibility::Hidden;
        }
        return;
    };
    // Fixed parts first, then as many clutter entities as the scene has had at most.
    let mut wanted: Vec<Part> = vec![Part::Background, Part::Target, Part::Goal];
    wanted.extend((0..GRIPPER_PARTS.len()).map(Part::Gripper));
    wanted.extend((0..4).map(Part::Border));
    wanted.extend((0..scene.clutter.len()).map(Part::Clutter));
    let have = *spawned;
    for &part in wanted.iter().skip(have) {
        let mesh = if part == Part::Target { assets.disc.clone() } else { assets.square.clone() };
        let material = materials.add(ColorMaterial::from_color(colour(palette_colour(&scene.palette, part))));
        let t = part_transform(scene, part).unwrap_or_default();
        commands.spawn((part, Mesh2d(mesh), MeshMaterial2d(material), t, Visibility::Visible, Name::new(format!("{part:?}"))));
    }
    *spawned = have.max(wanted.len());
    for (part, mut t, mut vis, mat) in &mut parts {
        match part_transform(scene, *part) {
            Some(nt) => {
                if *t != nt {
                    *t = nt;
                }
                vis.set_if_neq(Visibility::Visible);
                let want = colour(palette_colour(&scene.palette, *part));
                if let Some(m) = materials.get(&mat.0)
                    && m.color != want
                    && let Some(mut m) = materials.get_mut(&mat.0)
                {
                    m.color = want;
                }
            }
            None => {
                vis.set_if_neq(Visibility::Hidden);
            }
        }
    }
}

/// The fixed view looks at the world's centre; the agent view follows the gripper and
/// turns with it so that its heading points up.
fn follow_camera(table: Res<TableScene>, mut cam: Query<&mut Transform, With<WorldCamera>>) {
    let Ok(mut t) = cam.single_mut() else { return };
    let want = match (&table.scene, table.agent_view) {
        (Some(s), true) => Transform {
            translation: Vec3::new(s.gripper[0], s.gripper[1], 100.0),
            rotation: Quat::from_rotation_z(s.gripper[2] - std::f32::consts::FRAC_PI_2),
            ..default()
        },
        _ => Transform::from_xyz(WORLD_SIZE / 2.0, WORLD_SIZE / 2.0, 100.0),
    };
    if *t != want {
        *t = want;
    }
}

/// Fits the world camera into the part of the window that the egui panels leave free.
/// Sizes are in logical pixels, as egui reports them.
pub fn fit_viewport(camera: &mut Camera, window: &Window, left: f32, right: f32, top: f32, bottom: f32) {
    let scale = window.scale_factor();
    let (w, h) = (window.physical_width(), window.physical_height());
    let x = ((left * scale) as u32).min(w.saturating_sub(1));
    let y = ((top * scale) as u32).min(h.saturating_sub(1));
    let vw = w.saturating_sub(x + (right * scale) as u32).max(1);
    let vh = h.saturating_sub(y + (bottom * scale) as u32).max(1);
    let vp = Viewport { physical_position: UVec2::new(x, y), physical_size: UVec2::new(vw, vh), ..default() };
    if camera.viewport.as_ref().is_none_or(|c| c.physical_position != vp.physical_position || c.physical_size != vp.physical_size) {
        camera.viewport = Some(vp);
    }
}

/// The scene of a level's layout as placed (before any physics), with SPEC §4's colours.
pub fn scene_of_layout(layout: &Layout) -> Scene {
    Scene {
        gripper: [layout.gripper.x, layout.gripper.y, layout.gripper.angle],
        goal: SceneBox { pose: [layout.goal.x, layout.goal.y, layout.goal.angle], half: [GOAL_HALF, GOAL_HALF] },
        target: [layout.target.x, layout.target.y],
        target_radius: TARGET_RADIUS,
        clutter: layout.clutter.iter().map(|c| SceneBox { pose: [c.x, c.y, c.angle], half: [c.w / 2.0, c.h / 2.0] }).collect(),
        palette: Palette::default(),
    }
}
