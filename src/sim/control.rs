//! Applying the agent's action to the gripper (SPEC §3).

use super::{Action, Gripper, PendingAction, SimConfig};
use crate::config::GripperControl;
use bevy::prelude::*;
use bevy_rapier2d::prelude::Velocity;

/// The heading (radians, CCW from +x) of a 2-D transform.
pub fn heading(t: &Transform) -> f32 {
    let f = t.rotation * Vec3::X;
    f.y.atan2(f.x)
}

/// A transform's planar pose: x, y and [`heading`].
pub fn pose(t: &Transform) -> [f32; 3] {
    [t.translation.x, t.translation.y, heading(t)]
}

/// The gripper's new velocity for an action, from its heading and current velocity.
pub fn drive(control: GripperControl, action: Action, heading: f32, speed: f32, ang_speed: f32, v: Velocity) -> Velocity {
    let along = Vec2::new(heading.cos(), heading.sin()) * speed;
    let (lin, ang) = match (control, action) {
        (GripperControl::Momentum, Action::Forward) => (along, v.angular),
        (GripperControl::Momentum, Action::Backward) => (-along, v.angular),
        (GripperControl::Momentum, Action::TurnLeft) => (v.linear, ang_speed),
        (GripperControl::Momentum, Action::TurnRight) => (v.linear, -ang_speed),
        (GripperControl::Direct, Action::Forward) => (along, 0.0),
        (GripperControl::Direct, Action::Backward) => (-along, 0.0),
        (GripperControl::Direct, Action::TurnLeft) => (Vec2::ZERO, ang_speed),
        (GripperControl::Direct, Action::TurnRight) => (Vec2::ZERO, -ang_speed),
    };
    Velocity { linear: lin, angular: ang }
}

/// Sets the gripper's velocity from the pending action; with no action it stays as it is.
pub fn apply_action(action: Res<PendingAction>, config: Res<SimConfig>, mut gripper: Query<(&Transform, &mut Velocity), With<Gripper>>) {
    let Some(action) = action.0 else { return };
    let c = &config.env;
    for (t, mut v) in &mut gripper {
        *v = drive(c.gripper_control, action, heading(t), c.agent_speed, c.agent_ang_speed, *v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn momentum_keeps_the_other_component() {
        let v0 = Velocity { linear: Vec2::new(0.0, 300.0), angular: 1.0 };
        let v = drive(GripperControl::Momentum, Action::TurnRight, 0.0, 300.0, 4.91, v0);
        assert_eq!(v.linear, v0.linear);
        assert_eq!(v.angular, -4.91);
        let v = drive(GripperControl::Momentum, Action::Forward, 0.0, 300.0, 4.91, v0);
        assert_eq!(v.linear, Vec2::new(300.0, 0.0));
        assert_eq!(v.angular, 1.0);
    }

    #[test]
    fn direct_zeroes_the_other_component() {
        let v0 = Velocity { linear: Vec2::new(0.0, 300.0), angular: 1.0 };
        let v = drive(GripperControl::Direct, Action::TurnLeft, 0.0, 300.0, 4.91, v0);
        assert_eq!(v.linear, Vec2::ZERO);
        assert_eq!(v.angular, 4.91);
        let v = drive(GripperControl::Direct, Action::Backward, std::f32::consts::FRAC_PI_2, 300.0, 4.91, v0);
        assert!((v.linear - Vec2::new(0.0, -300.0)).length() < 1e-3);
        assert_eq!(v.angular, 0.0);
    }
}
