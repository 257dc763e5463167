//! Ground friction: top-down Coulomb friction against the table (SPEC §2).

use super::{DT, EpisodeParams, G, GroundFriction};
use bevy::prelude::*;
use bevy_rapier2d::prelude::*;

/// Reduces a speed by `decel · dt`, stopping at zero rather than reversing.
pub fn decelerate(speed: f32, decel: f32, dt: f32) -> f32 {
    (speed - decel * dt).max(0.0)
}

/// Slows every dynamic body's linear velocity by `µ·g·dt` and its spin by `µ·g/r·dt`,
/// never reversing either within the frame. Works on rapier's bodies directly, between
/// the sync and the step, so a physics frame needs no ECS round trip.
pub fn ground_friction(params: Res<EpisodeParams>, mut sets: Query<&mut RapierRigidBodySet>, bodies: Query<(&RapierRigidBodyHandle, &GroundFriction)>) {
    let mu = params.friction_coeff;
    if mu <= 0.0 {
        return;
    }
    for mut set in &mut sets {
        for (handle, f) in &bodies {
            // A body at rest is only read: `get_mut` would list it as modified, and rapier
            // rebuilds that list (a fresh allocation) every frame.
            let Some(body) = set.bodies.get(handle.0) else { continue };
            let (v, w) = (body.linvel(), body.angvel());
            let speed = v.length();
            if speed == 0.0 && w == 0.0 {
                continue;
            }
            let Some(body) = set.bodies.get_mut(handle.0) else { continue };
            if speed > 0.0 {
                let new = decelerate(speed, mu * G, DT);
                body.set_linvel(v * (new / speed), false);
            }
            if w != 0.0 {
                let new = decelerate(w.abs(), mu * G / f.radius_of_gyration, DT);
                body.set_angvel(new.copysign(w), false);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn never_reverses() {
        assert_eq!(decelerate(1.0, 981.0 * 0.2, DT), 0.0);
        assert!((decelerate(100.0, 981.0 * 0.2, DT) - (100.0 - 3.924)).abs() < 1e-4);
    }
}
