//! What a recording's messages look like on the wire.
//!
//! - The viewer channels (`/bge/obs`, `/bge/scene`, `/tf`) are Foxglove's own typed
//!   messages from the `foxglove` crate, protobuf-encoded, each with the crate's embedded
//!   schema (a `FileDescriptorSet`): what Foxglove and Lichtblick decode natively.
//! - The `bge.*` channels stay JSON. Their JSON schemas are derived from the Rust message
//!   types themselves ([`schema_by_example`] over a fully populated sample serialised by
//!   serde), so a field added to a message is in its schema too. They use only what
//!   Lichtblick's JSON-schema reader accepts: one `type` per node, `properties` on every
//!   object, `items` on every array (optional fields are left out of a message rather
//!   than written as `null`).

use super::{BodyInfo, EpisodeMsg, StateMsg, StepMsg};
use crate::config::EnvConfig;
use crate::sim::{CurriculumState, LeftWorld, Outcome, Palette, StepRecord};
use crate::state::BodyState;
use foxglove::Encode;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, FrameTransforms, Pose, Quaternion, RawImage, SceneEntity, SceneEntityDeletion,
    SceneUpdate, Timestamp, Vector3, scene_entity_deletion,
};
use serde_json::{Map, Value, json};

/// The frame of the table (world px scaled to metres).
pub const WORLD_FRAME: &str = "world";
/// The agent-centric observation's frame, the gripper's (the image's up is the heading).
pub const AGENT_FRAME: &str = "agent";

/// Metres per world pixel in the 3-D scene (100 px = 1 m).
const M: f64 = 0.01;

/// A JSON schema for values shaped like `sample`: objects list their properties, arrays
/// their items (from the first element), numbers are `integer` or `number` as serde wrote
/// them. `sample` must have every optional field present and every array non-empty.
pub fn schema_by_example(sample: &Value) -> Value {
    match sample {
        Value::Null => json!({ "type": "null" }),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::Number(n) => json!({ "type": if n.is_f64() { "number" } else { "integer" } }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Array(items) => json!({ "type": "array", "items": items.first().map(schema_by_example).unwrap_or(json!({ "type": "number" })) }),
        Value::Object(fields) => {
            let properties: Map<String, Value> = fields.iter().map(|(k, v)| (k.clone(), schema_by_example(v))).collect();
            json!({ "type": "object", "properties": properties })
        }
    }
}

fn titled(title: &str, sample: impl serde::Serialize) -> Value {
    let mut s = schema_by_example(&serde_json::to_value(sample).unwrap_or(Value::Null));
    if let Value::Object(m) = &mut s {
        m.insert("title".into(), Value::String(title.into()));
    }
    s
}

/// A sample episode header with every optional field present (for its schema).
fn sample_episode() -> EpisodeMsg {
    EpisodeMsg {
        episode: 0,
        seed: Some(0),
        level: String::new(),
        level_attachment: String::new(),
        config: EnvConfig::default(),
        curriculum: Some(CurriculumState { radius: 0.5, clutter: 0, successes: 0 }),
        policy: String::new(),
        policy_sha256: Some(String::new()),
        start_time_ns: 0,
        steps: 0,
        outcome: Some(Outcome::Success),
        left_world: Some(LeftWorld::Goal),
        episode_return: 0.5,
        palette: Palette::default(),
        bodies: vec![BodyInfo { name: crate::sim::BodyId::Gripper, half: [0.5, 0.5] }],
        target: [0.5; 3],
        raster: Some(String::new()),
    }
}

fn sample_step() -> StepMsg {
    let record = StepRecord {
        step: 0,
        action: Some(0),
        reward: 0.5,
        episode_return: 0.5,
        terminated: false,
        truncated: false,
        success: false,
        failure: false,
        left_world: Some(LeftWorld::Goal),
        d_gg: 0.5,
        d_gt: 0.5,
        frames: 0,
    };
    StepMsg { episode: 0, record }
}

fn sample_state() -> StateMsg {
    StateMsg { episode: 0, step: 0, bodies: vec![BodyState { name: crate::sim::BodyId::Gripper, pose: [0.5; 3], velocity: [0.5; 3] }] }
}

/// `bge.Episode`'s JSON schema: its seeds are strings of a u64's digits ([`super::u64_text`]).
pub fn episode_schema() -> String {
    let mut s = titled("bge.Episode", sample_episode());
    for path in [&["seed"][..], &["config", "seed"]] {
        u64_text_field(&mut s, path);
    }
    s.to_string()
}

/// Marks the string field at `path` (property names from the root) as a u64 written as text.
fn u64_text_field(schema: &mut Value, path: &[&str]) {
    let mut node = schema;
    for key in path {
        node = &mut node["properties"][*key];
    }
    if let Value::Object(m) = node {
        m.insert("type".into(), Value::String("string".into()));
        m.insert("pattern".into(), Value::String(super::u64_text::PATTERN.into()));
        m.insert("description".into(), Value::String(super::u64_text::DESCRIPTION.into()));
    }
}

/// `bge.Step`'s JSON schema.
pub fn step_schema() -> String {
    titled("bge.Step", sample_step()).to_string()
}

/// `bge.State`'s JSON schema.
pub fn state_schema() -> String {
    titled("bge.State", sample_state()).to_string()
}

/// A Foxglove message type's schema (name, encoding, data) as the crate embeds it.
pub fn foxglove_schema<T: Encode>() -> foxglove::Schema {
    T::get_schema().expect("every foxglove message type carries its schema")
}

/// The protobuf bytes of a Foxglove message into `buf`, replacing what it held (its
/// allocation is reused from message to message).
pub fn encode_into<T: Encode>(msg: &T, buf: &mut Vec<u8>) {
    buf.clear();
    buf.reserve(msg.encoded_len().unwrap_or(256));
    // Encoding into a growable Vec cannot run out of room.
    let _ = msg.encode(buf);
}

/// A log time (ns) as a Foxglove timestamp.
pub fn timestamp(t_ns: u64) -> Timestamp {
    Timestamp::new((t_ns / 1_000_000_000).min(u32::MAX as u64) as u32, (t_ns % 1_000_000_000) as u32)
}

fn colour(c: [u8; 3]) -> Option<Color> {
    Some(Color { r: c[0] as f64 / 255.0, g: c[1] as f64 / 255.0, b: c[2] as f64 / 255.0, a: 1.0 })
}

fn yaw(angle: f64) -> Option<Quaternion> {
    let h = angle / 2.0;
    Some(Quaternion { x: 0.0, y: 0.0, z: h.sin(), w: h.cos() })
}

fn translation(p: [f32; 3]) -> Option<Vector3> {
    Some(Vector3 { x: p[0] as f64 * M, y: p[1] as f64 * M, z: 0.0 })
}

/// A box: centre (px, in its entity's frame), rotation, height of its centre, size (m) and
/// colour.
fn cube(x: f32, y: f32, angle: f32, z: f64, size: [f64; 3], c: [u8; 3]) -> CubePrimitive {
    CubePrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: x as f64 * M, y: y as f64 * M, z }), orientation: yaw(angle as f64) }),
        size: Some(Vector3 { x: size[0], y: size[1], z: size[2] }),
        color: colour(c),
    }
}

/// The frame a body's scene entity hangs in, a child of [`WORLD_FRAME`] at the body's pose
/// (+x its heading): its name, `gripper`, `goal` or `clutter N`.
pub fn body_frame(name: crate::sim::BodyId) -> String {
    name.to_string()
}

/// The table seen from above, once per episode, as a `foxglove.SceneUpdate` at `t_ns`: it
/// first deletes the last episode's entities, then adds the table and the target disc in
/// the world frame and one box entity per body (the gripper's three parts) in the body's
/// own frame, frame-locked, so that the per-step `/tf` moves them ([`ViewerMessages::tf`]).
pub fn scene_update(ep: &EpisodeMsg, t_ns: u64) -> SceneUpdate {
    let ts = Some(timestamp(t_ns));
    let pal = &ep.palette;
    let [tx, ty, tr] = ep.target;
    let d = 2.0 * tr as f64 * M;
    let target = CylinderPrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: tx as f64 * M, y: ty as f64 * M, z: 0.0 }), orientation: yaw(0.0) }),
        size: Some(Vector3 { x: d, y: d, z: 0.005 }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: colour(pal.target),
    };
    let entity = |frame_id: String, id: String, frame_locked: bool, cubes: Vec<CubePrimitive>, cylinders: Vec<CylinderPrimitive>| SceneEntity {
        timestamp: ts,
        frame_id,
        id,
        lifetime: Some(Duration::default()),
        frame_locked,
        cubes,
        cylinders,
        ..Default::default()
    };
    let table = vec![cube(400.0, 400.0, 0.0, -0.01, [8.0, 8.0, 0.01], pal.background)];
    let mut entities = vec![entity(WORLD_FRAME.into(), "table".into(), false, table, vec![target])];
    for b in &ep.bodies {
        let cubes = if b.name == crate::sim::BodyId::Gripper {
            crate::sim::gripper_parts_at([0.0; 3])
                .into_iter()
                .map(|([x, y, a], [hx, hy])| cube(x, y, a, 0.2, [2.0 * hx as f64 * M, 2.0 * hy as f64 * M, 0.4], pal.gripper))
                .collect()
        } else {
            let c = if b.name == crate::sim::BodyId::Goal { pal.goal } else { pal.clutter };
            vec![cube(0.0, 0.0, 0.0, 0.1, [2.0 * b.half[0] as f64 * M, 2.0 * b.half[1] as f64 * M, 0.2], c)]
        };
        entities.push(entity(body_frame(b.name), b.name.to_string(), true, cubes, vec![]));
    }
    let deletions = vec![SceneEntityDeletion { timestamp: ts, r#type: scene_entity_deletion::Type::All as i32, id: String::new() }];
    SceneUpdate { deletions, entities }
}

/// The per-step viewer messages of one episode, kept as templates whose strings are made
/// once: each step only sets the numbers (poses, time) and the frame, so writing a step
/// allocates nothing but the encoded bytes' reused buffer.
pub struct ViewerMessages {
    tf: FrameTransforms,
    /// For each transform, the index of its body in a step's poses (`None`: fixed).
    tf_body: Vec<Option<usize>>,
    obs: RawImage,
}

impl ViewerMessages {
    /// The templates for `ep`'s bodies and observation (`channels` per pixel).
    pub fn new(ep: &EpisodeMsg, channels: usize) -> ViewerMessages {
        let t = |parent: &str, child: String| FrameTransform {
            timestamp: None,
            parent_frame_id: parent.into(),
            child_frame_id: child,
            translation: translation([0.0; 3]),
            rotation: yaw(0.0),
        };
        // `world → gripper` first (the 3-D panel follows it) and `gripper → agent` (the
        // observation's frame: the same pose), then `world → body` for the other bodies.
        let gripper = ep.bodies.iter().position(|b| b.name == crate::sim::BodyId::Gripper);
        let gripper_frame = body_frame(crate::sim::BodyId::Gripper);
        let mut transforms = vec![t(WORLD_FRAME, gripper_frame.clone()), t(&gripper_frame, AGENT_FRAME.into())];
        let mut tf_body = vec![gripper, None];
        for (i, b) in ep.bodies.iter().enumerate().filter(|(i, _)| Some(*i) != gripper) {
            transforms.push(t(WORLD_FRAME, body_frame(b.name)));
            tf_body.push(Some(i));
        }
        let obs = RawImage {
            timestamp: None,
            frame_id: AGENT_FRAME.into(),
            width: 84,
            height: 84,
            encoding: if channels == 1 { "mono8" } else { "rgb8" }.into(),
            step: (84 * channels) as u32,
            data: Default::default(),
        };
        ViewerMessages { tf: FrameTransforms { transforms }, tf_body, obs }
    }

    /// The step's `foxglove.FrameTransforms` at `t_ns`, from its bodies' poses (in the
    /// header's order).
    pub fn tf(&mut self, t_ns: u64, poses: &[[f32; 3]]) -> &FrameTransforms {
        let ts = Some(timestamp(t_ns));
        for (tr, body) in self.tf.transforms.iter_mut().zip(&self.tf_body) {
            tr.timestamp = ts;
            if let Some(p) = body.and_then(|i| poses.get(i)) {
                tr.translation = translation(*p);
                tr.rotation = yaw(p[2] as f64);
            }
        }
        &self.tf
    }

    /// The step's newest observation frame (interleaved 84 × 84 × channels) as a
    /// `foxglove.RawImage` at `t_ns` in the agent's frame (the frame's bytes are moved in,
    /// not copied).
    pub fn obs(&mut self, t_ns: u64, frame: Vec<u8>) -> &RawImage {
        self.obs.timestamp = Some(timestamp(t_ns));
        self.obs.data = frame.into();
        &self.obs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every node of a schema has one type; objects have properties, arrays items.
    fn strict(s: &Value) {
        let t = s["type"].as_str().unwrap_or_else(|| panic!("no single type: {s}"));
        match t {
            "object" => s["properties"].as_object().expect("an object without properties").values().for_each(strict),
            "array" => strict(&s["items"]),
            "null" => panic!("a null-typed field: {s}"),
            _ => {}
        }
    }

    #[test]
    fn bge_schemas_are_strict_and_cover_every_field() {
        for text in [episode_schema(), step_schema(), state_schema()] {
            let s: Value = serde_json::from_str(&text).unwrap();
            strict(&s);
        }
        let s: Value = serde_json::from_str(&episode_schema()).unwrap();
        assert_eq!(s["title"], "bge.Episode");
        assert_eq!(s["properties"]["config"]["properties"]["agent_speed"]["type"], "number");
        assert_eq!(s["properties"]["config"]["properties"]["max_timesteps"]["type"], "integer");
        assert_eq!(s["properties"]["left_world"]["type"], "string");
        for seed in [&s["properties"]["seed"], &s["properties"]["config"]["properties"]["seed"]] {
            assert_eq!(seed["type"], "string");
            assert_eq!(seed["pattern"], crate::record::u64_text::PATTERN);
            assert!(seed["description"].as_str().unwrap().contains("decimal string"));
        }
        assert_eq!(s["properties"]["steps"]["type"], "integer");
    }

    #[test]
    fn left_world_is_text_and_the_first_format_still_reads() {
        let mut step = sample_step();
        step.record.left_world = Some(LeftWorld::Clutter(2));
        let v = serde_json::to_value(&step).unwrap();
        assert_eq!(v["left_world"], "clutter 2");
        assert_eq!(serde_json::from_value::<StepMsg>(v.clone()).unwrap(), step);
        let mut old = v;
        old["left_world"] = json!({ "clutter": 2 });
        assert_eq!(serde_json::from_value::<StepMsg>(old.clone()).unwrap().record.left_world, Some(LeftWorld::Clutter(2)));
        old["left_world"] = json!("table");
        assert!(serde_json::from_value::<StepMsg>(old).unwrap_err().to_string().contains("\"table\" names no body"));
        step.record.left_world = None;
        step.record.action = None;
        let v = serde_json::to_value(&step).unwrap();
        assert!(v.get("left_world").is_none() && v.get("action").is_none(), "absent optional fields are left out: {v}");
        assert_eq!(serde_json::from_value::<StepMsg>(v).unwrap(), step);
    }

    #[test]
    fn viewer_messages_round_trip_through_protobuf() {
        use prost::Message;
        let mut ep = sample_episode();
        ep.bodies.push(BodyInfo { name: crate::sim::BodyId::Goal, half: [10.0, 10.0] });
        let mut v = ViewerMessages::new(&ep, 3);
        let mut buf = Vec::new();
        encode_into(v.obs(1_500_000_000, vec![1, 2, 3]), &mut buf);
        let back = RawImage::decode(buf.as_slice()).unwrap();
        assert_eq!(back.encoding, "rgb8");
        assert_eq!(&back.data[..], &[1, 2, 3]);
        assert_eq!(back.timestamp, Some(Timestamp::new(1, 500_000_000)));
        // Each step sets the poses and the time of every transform, the agent's fixed.
        encode_into(v.tf(2_000_000_000, &[[100.0, 200.0, 0.5], [300.0, 400.0, 1.0]]), &mut buf);
        let back = FrameTransforms::decode(buf.as_slice()).unwrap();
        let pairs: Vec<_> = back.transforms.iter().map(|t| (t.parent_frame_id.as_str(), t.child_frame_id.as_str())).collect();
        assert_eq!(pairs, [("world", "gripper"), ("gripper", "agent"), ("world", "goal")]);
        assert!(back.transforms.iter().all(|t| t.timestamp == Some(Timestamp::new(2, 0))));
        let [g, a, o] = [0, 1, 2].map(|i| back.transforms[i].translation.unwrap());
        assert_eq!((g.x, g.y, a.x, a.y, o.x, o.y), (1.0, 2.0, 0.0, 0.0, 3.0, 4.0));
        assert_eq!(back.transforms[2].rotation, yaw(1.0));
        // The scene: the last episode's entities deleted, the table and one frame-locked
        // entity per body.
        let scene = scene_update(&ep, 7);
        assert_eq!(scene.deletions.len(), 1);
        let ids: Vec<_> = scene.entities.iter().map(|e| (e.id.as_str(), e.frame_id.as_str(), e.frame_locked)).collect();
        assert_eq!(ids, [("table", "world", false), ("gripper", "gripper", true), ("goal", "goal", true)]);
        assert_eq!(scene.entities[1].cubes.len(), 3);
        assert_eq!(foxglove_schema::<RawImage>().name, "foxglove.RawImage");
        assert_eq!(foxglove_schema::<RawImage>().encoding, "protobuf");
    }
}
