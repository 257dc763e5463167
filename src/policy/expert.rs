//! The privileged expert: a controller that reads the world (every pose and velocity,
//! through [`crate::state::Snapshot`]) instead of the pixels. It is the upper reference in
//! every evaluation table and the teacher that pixel students imitate (`bge-distill`:
//! behaviour cloning, then DAgger), so it must be able to label any state a student visits.
//!
//! Two layers:
//! - [`decide`], a reactive controller (one decision from one snapshot). It picks a *shot
//!   line*: one of the gripper's lattice directions (under `momentum` it can only travel
//!   along the 16 directions its heading visits) through the goal, the one passing closest
//!   to the target with room behind the goal to line up. Far from the line it goes round the
//!   goal on a circle to the line's back end; on the line it closes the lateral gap, then
//!   drives through the goal, keeping the heading in the narrowest band the spin allows so a
//!   carried goal stays in the mouth. Clutter is passed tangentially, and a safety filter
//!   overrides any action that would, within two steps, bring the gripper's reach onto
//!   clutter (or onto the goal while going round it) or its centre out of the world.
//! - [`Expert`], which improves that controller by rollouts: it replays the state in a
//!   scratch copy of the physics (an exact one: [`Env::save_state`] loaded into a scratch
//!   environment of the same level), tries each action (once, and held for
//!   three steps) followed by the reactive controller, and takes another action than the
//!   reactive one only when its rollout ends clearly better (success sooner, then the goal
//!   resting nearer the target; a failure worst).
//!
//! The physics it plays against: under `momentum` the gripper never stops once moved and
//! keeps spinning once turned; a knocked goal leaves the mouth at about 4/3 of the gripper's
//! speed and slides v²/(2µg), 300 to 400 px. Under `direct` it stops after every step and
//! turns in place about its centroid, so states repeat exactly: there [`decide`] checks each
//! turn one pose ahead (a turn that the next pose would undo is a dither, and it drives
//! instead), the loop memory is longer ([`LOOP_MEMORY_DIRECT`]), and a rollout replaces the
//! reactive choice only on an outcome (`OVERRIDE_MARGIN_DIRECT`). Under `momentum` the
//! decisions are those of the controller as it was written for it.

use super::{Member, Policy, PolicyError};
use crate::config::{EnvConfig, GripperControl};
use crate::env::Env;
use crate::sim::exact::SimState;
use crate::sim::{Action, DT};
use crate::state::{Snapshot, snapshot, to_frame};
use bevy::math::Vec2;
use std::collections::VecDeque;
use std::f32::consts::PI;

/// The line pursuit aims this far ahead of the gripper's projection on the line, px.
const LOOKAHEAD: f32 = 60.0;
/// The push cone reaches this far ahead of the goal's centre (the carried goal sits
/// slightly ahead of the mouth's centre), px.
const PUSH_AHEAD: f32 = 8.0;
/// The push cone's half-width at the goal: the mouth's slack plus the wobble, px.
const PUSH_SLACK: f32 = 22.0;
/// Radius of the circle the gripper follows round the goal, px.
const ROUND_RADIUS: f32 = 105.0;
/// A carried goal whose course passes within this fraction of the target's radius keeps it.
const ON_COURSE: f32 = 0.6;
/// On the shot line when the lateral offset is within this, px.
const LINE_TOLERANCE: f32 = 5.0;
/// Less room than this behind the goal (to the edge) and it is first pushed inwards, px.
const MIN_ROOM: f32 = 110.0;
/// Where going round ends: this far behind the goal on the push line, px.
const STAGING: f32 = 150.0;
/// Half-angle of the cone behind the goal in which the gripper lines up.
const CONE: f32 = 20.0 * PI / 180.0;
/// Keep the gripper's centre this far inside the world, px.
const EDGE_MARGIN: f32 = 15.0;
/// Clearance kept between the gripper's reach and obstacles, px.
const CLUTTER_CLEARANCE: f32 = 8.0;

/// Agent steps each rollout looks ahead (a knocked goal slides for about this long).
pub const HORIZON: usize = 32;

/// The expert: the reactive controller ([`decide`]) improved by rollouts. Each decision
/// plays the reactive choice from the current state in a scratch copy of the physics (the
/// environment's saved state, [`Env::save_state`], which continues exactly as the episode
/// would), then each action once and held for three steps,
/// each followed by the reactive controller up to [`HORIZON`] steps, and takes another
/// action only when its rollout ends clearly better (success soonest, then the goal
/// resting nearest the target; failure worst). The scratch environment is made on first
/// use and reused.
///
/// A one-step improvement over a truncated rollout can cycle: the override backs away from
/// what the reactive plan would do, the reactive plan drives back, and the episode returns
/// to the very same state every few steps until it is truncated. So the expert remembers
/// the states it decided at in the current episode (the last [`LOOP_MEMORY`]); back at one
/// of them, it looks [`LOOP_HORIZON_FACTOR`] times further ahead and takes the best action
/// it has not taken there before.
pub struct Expert {
    scratch: Option<Env>,
    /// Steps each rollout looks ahead; 0 acts on [`decide`] alone.
    pub horizon: usize,
    /// The states decided at in this episode, oldest first, with the action taken.
    visited: VecDeque<(Key, Action)>,
    /// The episode those states belong to: its seed and the step of the last decision.
    episode: Option<(Option<u64>, u32)>,
}

/// The states the loop memory holds under `momentum` (a cycle longer than this is not
/// recognised).
pub const LOOP_MEMORY: usize = 24;
/// The states it holds under `direct`, where the gripper stops after every step, so a
/// detour that comes back repeats exactly and the cycles are longer: on exp3 under
/// `direct` truncated episodes cycled through 31 states, the gripper going round the goal
/// and back while every rollout of [`HORIZON`] steps fell short of the push.
pub const LOOP_MEMORY_DIRECT: usize = 96;
/// How much further the rollouts look ahead from a state the episode returned to.
pub const LOOP_HORIZON_FACTOR: usize = 3;

/// What identifies a state for the loop memory: the gripper's pose and the goal's position.
#[derive(Debug, Clone, Copy)]
struct Key {
    gripper: Vec2,
    angle: f32,
    goal: Vec2,
}

impl Key {
    fn of(s: &Snapshot) -> Key {
        Key { gripper: s.gripper.pos, angle: s.gripper.angle, goal: s.goal.pos }
    }

    /// The same state, to within what one physics frame could change.
    fn matches(&self, o: &Key) -> bool {
        (self.gripper - o.gripper).length() < 1.5 && wrap(self.angle - o.angle).abs() < 0.03 && (self.goal - o.goal).length() < 1.5
    }
}

impl Default for Expert {
    fn default() -> Expert {
        Expert::new()
    }
}

impl Expert {
    /// An expert that looks [`HORIZON`] steps ahead.
    pub fn new() -> Expert {
        Expert { scratch: None, horizon: HORIZON, visited: VecDeque::new(), episode: None }
    }

    /// The expert's action for an environment's current state (forward before the first
    /// reset).
    pub fn action(&mut self, env: &Env) -> Action {
        let Some(s) = snapshot(env.world()) else { return Action::Forward };
        let c = env.config();
        let base = decide(c, &s);
        if self.horizon == 0 {
            return base;
        }
        // A new episode (or a jump back in time) forgets the states of the last one.
        let here = (env.episode_seed(), env.episode().steps);
        if self.episode.is_none_or(|(seed, step)| seed != here.0 || step >= here.1) {
            self.visited.clear();
        }
        self.episode = Some(here);
        let key = Key::of(&s);
        let tabu: Vec<Action> = self.visited.iter().filter(|(k, _)| k.matches(&key)).map(|(_, a)| *a).collect();
        let horizon = self.horizon;
        let Some(scratch) = self.scratch_for(env) else { return base };
        let action = choose(scratch, &env.save_state(), env.friction_coeff(), base, &tabu, horizon);
        let memory = if c.gripper_control == GripperControl::Direct { LOOP_MEMORY_DIRECT } else { LOOP_MEMORY };
        while self.visited.len() >= memory {
            self.visited.pop_front();
        }
        self.visited.push_back((key, action));
        action
    }

    /// The rollout score of each first action (the better of playing it once and holding
    /// it for three steps, then the reactive controller, [`HORIZON`] steps in all, whatever
    /// [`Expert::horizon`] is), indexed
    /// by [`Action::index`]: what a student can learn the expert's preferences from,
    /// ties included, rather than its one choice. Higher is better; the loop memory is
    /// neither read nor changed. All equal before the first reset.
    pub fn scores(&mut self, env: &Env) -> [f32; 4] {
        let mut out = [0.0; 4];
        if snapshot(env.world()).is_none() {
            return out;
        }
        let friction = env.friction_coeff();
        let state = env.save_state();
        let Some(scratch) = self.scratch_for(env) else { return out };
        // Always the default horizon, whatever this expert's own: one yardstick.
        for a in Action::ALL {
            out[a.index() as usize] = [1, 3].iter().map(|&r| rollout(scratch, &state, friction, a, r, HORIZON)).fold(f32::NEG_INFINITY, f32::max);
        }
        out
    }

    /// The scratch environment for `env`'s level (what its saved states load into), made if
    /// there is none or it was made for another level; `None` when it cannot be made.
    fn scratch_for(&mut self, env: &Env) -> Option<&mut Env> {
        if self.scratch.as_ref().is_none_or(|e| e.level() != env.level()) {
            let mut e = Env::new(env.level().clone()).ok()?;
            e.set_pixels(false);
            self.scratch = Some(e);
        }
        self.scratch.as_mut()
    }
}

/// The rollout choice from a snapshot: `base` unless another first action is clearly
/// better; at a state the episode returned to, the best action not in `tabu`, looking
/// further ahead.
fn choose(scratch: &mut Env, state: &SimState, friction: f32, base: Action, tabu: &[Action], horizon: usize) -> Action {
    let looping = !tabu.is_empty();
    let margin = if scratch.config().gripper_control == GripperControl::Direct { OVERRIDE_MARGIN_DIRECT } else { OVERRIDE_MARGIN };
    let horizon = if looping { horizon * LOOP_HORIZON_FACTOR } else { horizon };
    let allowed = |a: Action| !looping || !tabu.contains(&a) || tabu.len() >= Action::ALL.len();
    let base_score = rollout(scratch, state, friction, base, 1, horizon);
    if !looping && base_score >= SUCCESS_SCORE - 10_000.0 {
        return base; // the reactive plan already succeeds
    }
    // Another first action replaces the reactive one only when its rollout is clearly
    // better: near-equal scores would make the choice dither from step to step.
    let mut best = if allowed(base) { (base_score + if looping { 0.0 } else { margin }, base) } else { (f32::NEG_INFINITY, base) };
    for first in Action::ALL {
        if !allowed(first) {
            continue;
        }
        for repeat in [1, 3] {
            if first == base && repeat == 1 {
                continue;
            }
            let score = rollout(scratch, state, friction, first, repeat, horizon);
            if score > best.0 {
                best = (score, first);
            }
        }
    }
    best.1
}

const SUCCESS_SCORE: f32 = 100_000.0;
/// How much better (in px of the goal's resting distance to the target) another first
/// action's rollout must end for it to replace the reactive choice.
const OVERRIDE_MARGIN: f32 = 40.0;
/// The margin under `direct`: only an outcome (a success where the reactive plan's rollout
/// has none, or no failure where it fails) replaces the reactive choice. There the
/// reactive controller stops and turns in place, so it rarely needs a detour that a
/// truncated rollout would score better, and overriding it on resting distances sent
/// exp3's episodes round the goal and back in cycles of 30 to 100 states until they were
/// truncated: of 100 exp3 episodes (`--seed 777`) under `direct`, 0.92 won with the 40 px
/// margin (0.79 with the 24-state memory too), 0.99 with this one.
const OVERRIDE_MARGIN_DIRECT: f32 = 1000.0;
/// Weight of the gripper's distance to the goal in a rollout's score (getting to the goal
/// is progress too).
const GRIPPER_WEIGHT: f32 = 0.3;

/// Plays `first` (`repeat` times) then the reactive controller from the saved state for
/// `horizon` steps in all (or to the episode's truncation), in the scratch env: exactly the
/// episode's own continuation under those actions. Higher is better.
fn rollout(scratch: &mut Env, state: &SimState, friction: f32, first: Action, repeat: usize, horizon: usize) -> f32 {
    if scratch.load_state(state).is_err() {
        return f32::NEG_INFINITY;
    }
    let c = scratch.config().clone();
    let mut action = first;
    for t in 0..horizon {
        let Ok(r) = scratch.step(action.index() as i64) else { return f32::NEG_INFINITY };
        if r.record.terminated {
            return if r.info.is_success { SUCCESS_SCORE - 100.0 * t as f32 } else { -SUCCESS_SCORE + 100.0 * t as f32 };
        }
        if r.record.truncated {
            break; // the episode's end: scored where it stands
        }
        if t + 1 < repeat {
            continue;
        }
        match snapshot(scratch.world()) {
            Some(now) => action = decide(&c, &now),
            None => return f32::NEG_INFINITY,
        }
    }
    let e = scratch.episode();
    // The goal's distance to the target, where it would come to rest, and the gripper's
    // distance to the goal (a little).
    let rest = snapshot(scratch.world()).map(|n| {
        let v = n.goal.vel;
        let speed = v.length();
        let slide = if speed > 1.0 { v / speed * slide_distance(speed, friction) } else { Vec2::ZERO };
        let end = n.goal.pos + slide;
        let outside = !crate::inside_world(end.x, end.y);
        (end - n.target).length() + if outside { 2000.0 } else { 0.0 }
    });
    -(rest.unwrap_or(e.d_gt)) - GRIPPER_WEIGHT * e.d_gg
}

/// The expert as a [`Policy`]: each environment's [`Expert`] (scratch physics and loop
/// memory) lives in that environment's [`super::Memory`].
#[derive(Default)]
pub struct ExpertPolicy;

impl Policy for ExpertPolicy {
    fn act(&mut self, batch: &mut [Member<'_>], actions: &mut Vec<u8>) -> Result<(), PolicyError> {
        actions.clear();
        for m in batch {
            let expert = m.memory.expert.get_or_insert_with(|| Box::new(Expert::new()));
            actions.push(expert.action(m.env).index());
        }
        Ok(())
    }
}

fn wrap(a: f32) -> f32 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a < -PI {
        a += 2.0 * PI;
    }
    a
}

fn dir(a: f32) -> Vec2 {
    Vec2::new(a.cos(), a.sin())
}

fn angle_of(v: Vec2) -> f32 {
    v.y.atan2(v.x)
}

/// What the desired direction is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Pushing the goal in the mouth: forward only.
    Carry,
    /// On the line behind the goal, closing in: forward only.
    LineUp,
    /// Going round to the goal's far side: forward or backward.
    Round,
}

/// The expert's decision for a snapshot under a config.
///
/// Under `direct` a turn pivots in place, on the U's centroid behind the mouth, so the mouth
/// moves a few px, and every choice that depends on the mouth's position (the shot line's
/// lateral offset, the clearance round an obstacle, the tangent past it) can flip with it:
/// the plan at the turned pose turns back, the plan there turns again, and the episode
/// runs out turning left and right in place (exp1 and exp2 under `direct`: every episode
/// truncated). So a turn is checked one step ahead: when the plan at the pose it leads to
/// is the opposite turn, the gripper drives on its heading instead (the safety filter
/// permitting), which moves the mouth out of the dither. Under `momentum` the gripper
/// cannot turn in place and the decision is [`plan`]'s.
pub fn decide(c: &EnvConfig, s: &Snapshot) -> Action {
    let first = plan(c, s);
    if c.gripper_control != GripperControl::Direct || !matches!(first.action, Action::TurnLeft | Action::TurnRight) {
        return first.action;
    }
    let back = plan(c, &turned_in_place(c, s, first.action)).action;
    if back != opposite_turn(first.action) {
        return first.action;
    }
    let th = s.gripper.angle;
    let drive = if first.mode != Mode::Round || wrap(first.aim - th).abs() <= wrap(first.aim - th - PI).abs() { Action::Forward } else { Action::Backward };
    match safety(c, s, drive, first.mode) {
        None => drive,
        Some(_) => first.action,
    }
}

fn opposite_turn(a: Action) -> Action {
    match a {
        Action::TurnLeft => Action::TurnRight,
        Action::TurnRight => Action::TurnLeft,
        other => other,
    }
}

/// How far the U's centroid, the point a turn pivots on, lies behind the mouth's centre, px
/// (the palm's 800 px² centred 25 px behind, the fingers' 800 px² centred on it).
const PIVOT_BEHIND: f32 = 12.5;

/// The snapshot after one `direct` turning step: the heading one lattice step round, the
/// mouth carried round the centroid, the gripper still; the other bodies as they are.
fn turned_in_place(c: &EnvConfig, s: &Snapshot, turn: Action) -> Snapshot {
    let mut t = s.clone();
    let g = &mut t.gripper;
    let sign = if turn == Action::TurnLeft { 1.0 } else { -1.0 };
    let pivot = g.pos - dir(g.angle) * PIVOT_BEHIND;
    g.angle = wrap(g.angle + sign * turn_per_step(c));
    g.pos = pivot + dir(g.angle) * PIVOT_BEHIND;
    g.vel = Vec2::ZERO;
    g.spin = sign * c.agent_ang_speed;
    t
}

/// One reactive decision: the mode, the direction it aims at and the action.
struct Plan {
    mode: Mode,
    aim: f32,
    action: Action,
}

/// The reactive controller's decision for a snapshot, without [`decide`]'s look at the
/// next pose.
fn plan(c: &EnvConfig, s: &Snapshot) -> Plan {
    let g = &s.gripper;
    let p = g.pos;
    let th = g.angle;
    let goal = s.goal.pos;
    let delta = turn_per_step(c);
    let slide = slide_distance(c.agent_speed * KNOCK_SPEED, c.friction_coeff);
    // The goal in the gripper's frame.
    let q = to_frame(th, goal - p);
    let in_mouth = q.x > -8.0 && q.x < 30.0 && q.y.abs() < 18.0;
    let mut k = shot_direction(s, th, delta, slide);
    // Carrying on a course that passes the target: keep it (every change of the velocity
    // jostles the goal in the mouth).
    if in_mouth && g.vel.length() > 1.0 {
        let v = g.vel.normalize();
        let rel = s.target - goal;
        if rel.dot(v) > 0.0 && rel.perp_dot(v).abs() < s.target_radius * ON_COURSE {
            k = angle_of(v);
        }
    }
    let u = dir(k);
    let n = Vec2::new(-u.y, u.x);
    let staging = room_behind(goal, u).min(STAGING);
    let along = (p - goal).dot(u);
    let lateral = (p - goal).dot(n);
    let dist = (p - goal).length();
    let facing = wrap(th - k).abs() <= delta * 1.5;
    // A goal already sliding past the target is left alone.
    let (mode, aim) = if !in_mouth && goal_will_pass_target(c, s) {
        (Mode::Round, angle_of(p - goal))
    } else if in_mouth || (along < PUSH_AHEAD && lateral.abs() < ((-along).max(0.0) * CONE.tan()).max(PUSH_SLACK) && (facing || dist > REACH + 40.0)) {
        // Behind the goal on the shot line (a lattice direction, so the gripper can travel
        // exactly along it): close the lateral gap, then drive straight through the goal.
        let aim = if lateral.abs() <= LINE_TOLERANCE { k } else { angle_of(goal + u * (along + (2.0 * lateral.abs()).max(LOOKAHEAD)) - p) };
        (if in_mouth { Mode::Carry } else { Mode::LineUp }, aim)
    } else {
        // Round the goal towards its back side, on a circle.
        let rel = p - goal;
        let alpha = wrap(angle_of(rel) - angle_of(-u));
        let step = (55.0f32).to_radians();
        let next = if alpha.abs() <= step { 0.0 } else { alpha - alpha.signum() * step };
        let behind = goal - u * staging;
        let waypoint = if next == 0.0 { behind } else { goal + dir(angle_of(-u) + next) * ROUND_RADIUS };
        let lo = EDGE_MARGIN + 25.0;
        let waypoint = waypoint.clamp(Vec2::splat(lo), Vec2::splat(crate::WORLD_SIZE - lo));
        (Mode::Round, angle_of(waypoint - p))
    };
    let aim = avoid_obstacles(s, p, aim, mode);
    let mut action = steer(c, g.vel, g.spin, th, aim, mode != Mode::Round);
    if let Some(a) = safety(c, s, action, mode) {
        action = a;
    }
    Plan { mode, aim, action }
}

/// How far the gripper reaches from its mouth's centre (its palm corners), px: anything
/// whose bounding circle stays this far off is never touched, however the gripper spins.
const REACH: f32 = 50.0;

/// A knocked goal leaves the mouth faster than the gripper: about 4/3 of its speed (the
/// contact's position correction adds to it).
const KNOCK_SPEED: f32 = 4.0 / 3.0;

/// How far a body sliding at `speed` goes before ground friction `mu` stops it: v² / (2 µ g),
/// px (µ floored at 0.02, so a frictionless table still gives a finite reach).
fn slide_distance(speed: f32, mu: f32) -> f32 {
    speed * speed / (2.0 * mu.max(0.02) * crate::sim::G)
}

/// The heading change of one turning agent step, radians.
fn turn_per_step(c: &EnvConfig) -> f32 {
    c.agent_ang_speed * c.agent_act_repeat as f32 * DT
}

/// Whether the goal, sliding as it is, passes within the target's radius before it stops.
fn goal_will_pass_target(c: &EnvConfig, s: &Snapshot) -> bool {
    let v = s.goal.vel;
    let speed = v.length();
    if speed < 20.0 {
        return false;
    }
    let d = v / speed;
    let reach = slide_distance(speed, c.friction_coeff);
    let rel = s.target - s.goal.pos;
    let t = rel.dot(d).clamp(0.0, reach);
    (rel - d * t).length() < s.target_radius * 0.7
}

/// The shot direction: the lattice heading (the gripper can only travel along its 16
/// lattice directions) whose line through the goal passes closest to the target, among
/// those within reach of one knock and with room behind the goal to line up; when the
/// target is beyond one knock, the lattice direction nearest the bearing.
fn shot_direction(s: &Snapshot, th: f32, delta: f32, slide: f32) -> f32 {
    let goal = s.goal.pos;
    let rel = s.target - goal;
    let bearing = angle_of(rel);
    let dist = rel.length();
    let steps = (2.0 * PI / delta).round().max(4.0) as i32;
    let mut best = (f32::INFINITY, bearing);
    for i in 0..steps {
        let a = wrap(th + i as f32 * delta);
        let d = dir(a);
        let off = wrap(a - bearing).abs();
        // The gripper must fit behind the goal, with room to go round it.
        if off > 100f32.to_radians() || room_behind(goal, d) < MIN_ROOM {
            continue;
        }
        let cost = if dist < slide * 0.9 && off < 50f32.to_radians() && rel.dot(d) > 0.0 {
            rel.perp_dot(d).abs()
        } else {
            // Beyond one knock, or no direct line: the nearest direction, sideways last.
            dist * off.sin().max(0.0) + if off > 50f32.to_radians() { 400.0 } else { 0.0 }
        };
        if cost < best.0 {
            best = (cost, a);
        }
    }
    if best.0.is_infinite() {
        // No room anywhere (a corner): push towards the middle of the table.
        let centre = Vec2::splat(crate::WORLD_SIZE / 2.0);
        let i = (wrap(angle_of(centre - goal) - th) / delta).round();
        return wrap(th + i * delta);
    }
    best.1
}

/// How far the gripper can stand behind `goal` on the line towards `-u` before its centre
/// comes within the edge margin, px.
fn room_behind(goal: Vec2, u: Vec2) -> f32 {
    let lo = EDGE_MARGIN + 10.0;
    let hi = crate::WORLD_SIZE - lo;
    let d = -u;
    let mut t = f32::INFINITY;
    for (pos, v) in [(goal.x, d.x), (goal.y, d.y)] {
        if v > 1e-6 {
            t = t.min((hi - pos) / v);
        } else if v < -1e-6 {
            t = t.min((lo - pos) / v);
        }
    }
    t.max(0.0)
}

/// Bends a desired direction round the nearest obstacle it would run into: clutter always,
/// the goal too unless the gripper is lining up on it or carrying it.
fn avoid_obstacles(s: &Snapshot, p: Vec2, aim: f32, mode: Mode) -> f32 {
    let d = dir(aim);
    let mut best: Option<(f32, Vec2, f32)> = None;
    let goal = (mode == Mode::Round).then_some((s.goal.pos, s.goal.half.length()));
    let clutter = s.clutter.iter().map(|b| (b.pos, b.half.length()));
    for (pos, radius) in clutter.chain(goal) {
        let r = radius + REACH + CLUTTER_CLEARANCE;
        let rel = pos - p;
        let ahead = rel.dot(d);
        if ahead < -r * 0.5 || ahead > r + 60.0 {
            continue;
        }
        let side = rel.perp_dot(d);
        if side.abs() < r && best.is_none_or(|(a, _, _)| ahead < a) {
            best = Some((ahead, rel, r));
        }
    }
    let Some((_, rel, r)) = best else { return aim };
    let base = angle_of(rel);
    let dist = rel.length();
    // Pass on the side the direction already leans to, tangent to the clearance circle; from
    // inside the circle, head straight out.
    let side = if wrap(aim - base) >= 0.0 { 1.0 } else { -1.0 };
    if dist <= r {
        return base + side * (PI * 0.5 + 0.3);
    }
    base + side * ((r / dist).clamp(-1.0, 1.0).asin() + 0.05)
}

/// Under `direct`, a heading this fraction of a lattice step beyond the half-step tolerance
/// still drives (the hysteresis that keeps a turn's pivot from making the aim dither).
const DIRECT_SLACK: f32 = 0.15;

/// The action that best realises travel in direction `aim`.
fn steer(c: &EnvConfig, vel: Vec2, spin: f32, th: f32, aim: f32, forward_only: bool) -> Action {
    let delta = turn_per_step(c);
    let tol = delta * 0.5 + 1e-3;
    let e_f = wrap(aim - th);
    let e_b = wrap(aim - th - PI);
    let moving = vel.length() > 1.0;
    let e_v = if moving { wrap(aim - angle_of(vel)).abs() } else { PI };
    let spin_sign = if spin > 1e-3 {
        1.0
    } else if spin < -1e-3 {
        -1.0
    } else {
        0.0
    };
    // Which way of driving is closer to the aim, and its heading error.
    let (drive, err) = if forward_only || e_f.abs() <= e_b.abs() { (Action::Forward, e_f) } else { (Action::Backward, e_b) };
    let turn_towards = if err > 0.0 { Action::TurnLeft } else { Action::TurnRight };
    if c.gripper_control == GripperControl::Momentum && moving && e_v <= tol {
        // Already travelling the right way: keep the velocity and swing the heading in the
        // narrowest band the spin allows (between the two lattice headings nearest the
        // travel direction): a drive would re-set the same velocity but let the spin carry
        // the heading further off, and the wider swing knocks a carried goal out.
        let forward = wrap(th - angle_of(vel)).abs() <= PI / 2.0;
        let reference = if forward { angle_of(vel) } else { angle_of(vel) + PI };
        let off = wrap(th - reference);
        // Left of the band's reference: turn right; right of it: left; on it: reverse the spin.
        let turn_right = if off.abs() > tol * 0.5 { off > 0.0 } else { spin_sign > 0.0 };
        return if turn_right { Action::TurnRight } else { Action::TurnLeft };
    }
    if err.abs() <= tol {
        return drive;
    }
    if c.gripper_control == GripperControl::Direct {
        // A turn pivots on the centroid behind the mouth and so moves the mouth a few px,
        // which moves the aim too: an aim near the middle between two lattice headings is
        // then just beyond the tolerance of each, and turning left and right alternate
        // forever. Within a little more than half a lattice step, drive.
        return if err.abs() <= tol + DIRECT_SLACK * delta { drive } else { turn_towards };
    }
    // Momentum: a drive now sets the velocity along the heading; worth it when that is
    // better than the current velocity and the spin carries the heading on towards the aim.
    let better = err.abs() + 1e-3 < e_v;
    let spin_towards = spin_sign != 0.0 && spin_sign == err.signum();
    if better && spin_towards { drive } else { turn_towards }
}

/// Overrides an action that would, within the next two steps, take the gripper's centre
/// (or a carried goal) out of the world or bring its reach onto an obstacle (clutter; the
/// goal too while going round it), with the action that keeps the most clearance.
fn safety(c: &EnvConfig, s: &Snapshot, action: Action, mode: Mode) -> Option<Action> {
    let step_t = c.agent_act_repeat as f32 * DT;
    let th = s.gripper.angle;
    let p = s.gripper.pos;
    let lo = EDGE_MARGIN;
    let hi = crate::WORLD_SIZE - EDGE_MARGIN;
    let margin = |q: Vec2| (q.x - lo).min(hi - q.x).min(q.y - lo).min(hi - q.y);
    let vel_after = |a: Action| -> Vec2 {
        match (c.gripper_control, a) {
            (_, Action::Forward) => dir(th) * c.agent_speed,
            (_, Action::Backward) => -dir(th) * c.agent_speed,
            (GripperControl::Momentum, _) => s.gripper.vel,
            (GripperControl::Direct, _) => Vec2::ZERO,
        }
    };
    let goal = (mode == Mode::Round).then_some((s.goal.pos, s.goal.half.length()));
    let obstacles: Vec<(Vec2, f32)> = s.clutter.iter().map(|b| (b.pos, b.half.length())).chain(goal).collect();
    let clearance = |a: Action| -> f32 {
        let v = vel_after(a) * step_t;
        let mut m = f32::INFINITY;
        for k in 1..=2 {
            let q = p + v * k as f32;
            m = m.min(margin(q));
            if mode == Mode::Carry && a == Action::Forward {
                m = m.min(margin(s.goal.pos + v * k as f32) + EDGE_MARGIN - 22.0);
            }
            for (o, r) in &obstacles {
                m = m.min((q - *o).length() - (r + REACH));
            }
        }
        m
    };
    let now = clearance(action);
    // Already inside a clearance (or the margin): an action that does not make it worse
    // stands, so the gripper can turn its way out.
    let here = obstacles.iter().map(|(o, r)| (p - *o).length() - (r + REACH)).fold(margin(p), f32::min);
    if now >= here.min(0.0) - 0.5 {
        return None;
    }
    let best = [Action::Forward, Action::Backward, Action::TurnLeft, Action::TurnRight]
        .into_iter()
        .filter(|a| mode == Mode::Round || *a != Action::Backward || clearance(action) < -20.0)
        .max_by(|a, b| clearance(*a).total_cmp(&clearance(*b)))
        .unwrap_or(action);
    (best != action && clearance(best) > now + 1.0).then_some(best)
}
