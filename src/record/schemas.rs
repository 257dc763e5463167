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
use crate::state::BodyState;
use crate::sim::{CurriculumState, LeftWorld, Outcome, Palette, StepRecord};
use foxglove::Encode;
use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, Duration, FrameTransform, FrameTransforms, Pose, Quaternion, RawImage, SceneEntity, SceneUpdate, Timestamp,
    Vector3,
};
use serde_json::{Map, Value, json};

/// The frame of the table (world px scaled to metres).
pub const WORLD_FRAME: &str = "world";
/// The gripper's frame (its mouth's centre, +x its heading), child of [`WORLD_FRAME`].
pub const GRIPPER_FRAME: &str = "gripper";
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

fn titled(title: &str, sample: impl serde::Serialize) -> String {
    let mut s = schema_by_example(&serde_json::to_value(sample).unwrap_or(Value::Null));
    if let Value::Object(m) = &mut s {
        m.insert("title".into(), Value::String(title.into()));
    }
    s.to_string()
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

/// `bge.Episode`'s JSON schema.
pub fn episode_schema() -> String {
    titled("bge.Episode", sample_episode())
}

/// `bge.Step`'s JSON schema.
pub fn step_schema() -> String {
    titled("bge.Step", sample_step())
}

/// `bge.State`'s JSON schema.
pub fn state_schema() -> String {
    titled("bge.State", sample_state())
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

/// The newest observation frame (interleaved 84 × 84 × channels) as a `foxglove.RawImage`
/// in the agent's frame; the writer sets the timestamp.
pub fn raw_image(frame: Vec<u8>, channels: usize) -> RawImage {
    RawImage {
        timestamp: None,
        frame_id: AGENT_FRAME.into(),
        width: 84,
        height: 84,
        encoding: if channels == 1 { "mono8" } else { "rgb8" }.into(),
        step: (84 * channels) as u32,
        data: frame.into(),
    }
}

fn colour(c: [u8; 3]) -> Option<Color> {
    Some(Color { r: c[0] as f64 / 255.0, g: c[1] as f64 / 255.0, b: c[2] as f64 / 255.0, a: 1.0 })
}

fn yaw(angle: f64) -> Option<Quaternion> {
    let h = angle / 2.0;
    Some(Quaternion { x: 0.0, y: 0.0, z: h.sin(), w: h.cos() })
}

/// A box: centre (world px), rotation, height of its centre, size (m) and colour.
fn cube(x: f32, y: f32, angle: f32, z: f64, size: [f64; 3], c: [u8; 3]) -> CubePrimitive {
    CubePrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: x as f64 * M, y: y as f64 * M, z }), orientation: yaw(angle as f64) }),
        size: Some(Vector3 { x: size[0], y: size[1], z: size[2] }),
        color: colour(c),
    }
}

/// The table seen from above as a `foxglove.SceneUpdate` (the table, the target disc, the
/// clutter and goal boxes, the gripper's three parts) in the world frame; the writer sets
/// the timestamps (the message's entities').
pub fn scene_update(ep: &EpisodeMsg, state: &StateMsg) -> SceneUpdate {
    let pal = &ep.palette;
    let mut cubes = vec![cube(400.0, 400.0, 0.0, -0.01, [8.0, 8.0, 0.01], pal.background)];
    for (b, info) in state.bodies.iter().zip(&ep.bodies) {
        let [x, y, a] = b.pose;
        if b.name == crate::sim::BodyId::Gripper {
            for ([wx, wy, wa], [hx, hy]) in crate::sim::gripper_parts_at(b.pose) {
                cubes.push(cube(wx, wy, wa, 0.2, [2.0 * hx as f64 * M, 2.0 * hy as f64 * M, 0.4], pal.gripper));
            }
        } else {
            let c = if b.name == crate::sim::BodyId::Goal { pal.goal } else { pal.clutter };
            cubes.push(cube(x, y, a, 0.1, [2.0 * info.half[0] as f64 * M, 2.0 * info.half[1] as f64 * M, 0.2], c));
        }
    }
    let [tx, ty, tr] = ep.target;
    let d = 2.0 * tr as f64 * M;
    let target = CylinderPrimitive {
        pose: Some(Pose { position: Some(Vector3 { x: tx as f64 * M, y: ty as f64 * M, z: 0.0 }), orientation: yaw(0.0) }),
        size: Some(Vector3 { x: d, y: d, z: 0.005 }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: colour(pal.target),
    };
    SceneUpdate {
        deletions: vec![],
        entities: vec![SceneEntity {
            timestamp: None,
            frame_id: WORLD_FRAME.into(),
            id: "table".into(),
            lifetime: Some(Duration::default()),
            frame_locked: false,
            cubes,
            cylinders: vec![target],
            ..Default::default()
        }],
    }
}

/// `world → gripper` (the gripper's pose, so the 3-D panel can follow it) and
/// `gripper → agent` (the observation's frame: the same pose); the writer sets the
/// timestamps.
pub fn frame_transforms(state: &StateMsg) -> FrameTransforms {
    let pose = state.bodies.iter().find(|b| b.name == crate::sim::BodyId::Gripper).map(|b| b.pose).unwrap_or([0.0; 3]);
    let t = |parent: &str, child: &str, p: [f32; 3]| FrameTransform {
        timestamp: None,
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x: p[0] as f64 * M, y: p[1] as f64 * M, z: 0.0 }),
        rotation: yaw(p[2] as f64),
    };
    FrameTransforms { transforms: vec![t(WORLD_FRAME, GRIPPER_FRAME, pose), t(GRIPPER_FRAME, AGENT_FRAME, [0.0; 3])] }
}

/// Sets every timestamp of a step's viewer messages.
pub fn stamp(t_ns: u64, obs: &mut RawImage, scene: &mut SceneUpdate, tf: &mut FrameTransforms) {
    let ts = Some(timestamp(t_ns));
    obs.timestamp = ts;
    for e in &mut scene.entities {
        e.timestamp = ts;
    }
    for t in &mut tf.transforms {
        t.timestamp = ts;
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
        assert_eq!(s["properties"]["seed"]["type"], "integer");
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
        let mut img = raw_image(vec![1, 2, 3], 3);
        let mut scene = SceneUpdate::default();
        let mut tf = frame_transforms(&sample_state());
        stamp(1_500_000_000, &mut img, &mut scene, &mut tf);
        let mut buf = Vec::new();
        encode_into(&img, &mut buf);
        let back = RawImage::decode(buf.as_slice()).unwrap();
        assert_eq!(back.encoding, "rgb8");
        assert_eq!(&back.data[..], &[1, 2, 3]);
        assert_eq!(back.timestamp, Some(Timestamp::new(1, 500_000_000)));
        assert_eq!(foxglove_schema::<RawImage>().name, "foxglove.RawImage");
        assert_eq!(foxglove_schema::<RawImage>().encoding, "protobuf");
    }
}
