//! The outcome check after every physics frame, and the per-step measurements (SPEC §1, §5).

use super::control::pose;
use super::*;

fn inside(p: Vec2) -> bool {
    crate::inside_world(p.x, p.y)
}

/// After a physics frame: did the goal reach the target, did any body leave the world?
/// Reads rapier's bodies directly (the ECS transforms are written back once per step).
pub fn check_outcome(
    sets: Query<&RapierRigidBodySet>,
    bodies: Query<(&RapierRigidBodyHandle, Has<Gripper>, Has<GoalObject>, Option<&Clutter>)>,
    target: Query<(&Transform, &Target)>,
    mut outcome: ResMut<FrameOutcome>,
    mut episode: ResMut<EpisodeState>,
) {
    let Ok(set) = sets.single() else { return };
    episode.frames += 1;
    let mut left: Option<(usize, LeftWorld)> = None;
    let mut success = false;
    for (handle, is_gripper, is_goal, clutter) in &bodies {
        let Some(body) = set.bodies.get(handle.0) else { continue };
        let p = body.translation();
        let who = if is_gripper {
            (0, LeftWorld::Gripper)
        } else if is_goal {
            (1, LeftWorld::Goal)
        } else if let Some(c) = clutter {
            (2 + c.index, LeftWorld::Clutter(c.index))
        } else {
            continue;
        };
        if !inside(p) && left.is_none_or(|(rank, _)| who.0 < rank) {
            left = Some(who);
        }
        if is_goal {
            for (t, target) in &target {
                if p.distance(t.translation.truncate()) <= target.radius {
                    success = true;
                }
            }
        }
    }
    *outcome = FrameOutcome { success, left_world: left.map(|(_, w)| w) };
}

fn distances(gripper: &Transform, goal: &Transform, target: &Transform) -> (f32, f32) {
    let g = gripper.translation.truncate();
    let o = goal.translation.truncate();
    let t = target.translation.truncate();
    (g.distance(o), o.distance(t))
}

fn angle_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(std::f32::consts::TAU);
    d.min(std::f32::consts::TAU - d)
}

/// Whether a body moved between two poses (SPEC §5: ≥ 0.5 px or ≥ 0.01 rad).
pub fn moved(a: [f32; 3], b: [f32; 3]) -> bool {
    let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    d >= 0.5 || angle_diff(a[2], b[2]) >= 0.01
}

/// End of an agent step: distances, motion, the step count and the episode's outcome.
pub fn measure(
    gripper: Single<&Transform, With<Gripper>>,
    goal: Single<&Transform, With<GoalObject>>,
    target: Single<&Transform, With<Target>>,
    frame: Res<FrameOutcome>,
    config: Res<SimConfig>,
    mut episode: ResMut<EpisodeState>,
    curriculum: Option<ResMut<CurriculumState>>,
) {
    let (d_gg, d_gt) = distances(&gripper, &goal, &target);
    let e = &mut *episode;
    e.prev_d_gg = e.d_gg;
    e.prev_d_gt = e.d_gt;
    e.d_gg = d_gg;
    e.d_gt = d_gt;
    let (pg, po) = (pose(&gripper), pose(&goal));
    if moved(pg, e.prev_gripper) || moved(po, e.prev_goal) {
        e.notmoving = 0;
    } else {
        e.notmoving += 1;
    }
    e.prev_gripper = pg;
    e.prev_goal = po;
    e.steps += 1;
    e.left_world = frame.left_world;
    e.outcome = if frame.left_world.is_some() {
        Some(Outcome::Failure)
    } else if frame.success {
        Some(Outcome::Success)
    } else if e.steps >= config.env.max_timesteps {
        Some(Outcome::Truncated)
    } else {
        None
    };
    if e.outcome == Some(Outcome::Success)
        && let (Some(cur), Some(mut state)) = (&config.curriculum, curriculum)
    {
        state.on_success(cur, config.env.clutter_items);
    }
}

/// End of a reset: the initial distances every reward compares against.
pub fn measure_initial(
    gripper: Single<&Transform, With<Gripper>>,
    goal: Single<&Transform, With<GoalObject>>,
    target: Single<&Transform, With<Target>>,
    mut episode: ResMut<EpisodeState>,
    mut frame: ResMut<FrameOutcome>,
) {
    let (d_gg, d_gt) = distances(&gripper, &goal, &target);
    *frame = FrameOutcome::default();
    *episode = EpisodeState {
        d_gg,
        d_gt,
        prev_d_gg: d_gg,
        prev_d_gt: d_gt,
        init_total: d_gg + d_gt,
        best_total: d_gg + d_gt,
        best_gg: d_gg,
        best_gt: d_gt,
        prev_gripper: pose(&gripper),
        prev_goal: pose(&goal),
        ..EpisodeState::default()
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn motion_threshold() {
        assert!(!moved([0.0, 0.0, 0.0], [0.3, 0.3, 0.005]));
        assert!(moved([0.0, 0.0, 0.0], [0.5, 0.0, 0.0]));
        assert!(moved([0.0, 0.0, 0.0], [0.0, 0.0, 0.01]));
        let pi = std::f32::consts::PI - 1e-5;
        assert!(!moved([0.0, 0.0, pi], [0.0, 0.0, -pi]), "angles wrap around");
    }
}
