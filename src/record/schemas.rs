//! JSON schemas of the recorded messages, and the two Foxglove messages' JSON.

use super::{EpisodeMsg, StateMsg};
use base64::Engine;

/// `bge.Episode`.
pub const EPISODE: &str = r#"{"title":"bge.Episode","type":"object","properties":{
"episode":{"type":"integer"},"seed":{"type":["integer","null"]},"level":{"type":"string"},
"level_attachment":{"type":"string"},"config":{"type":"object"},"curriculum":{"type":["object","null"]},
"policy":{"type":"string"},"policy_sha256":{"type":["string","null"]},"start_time_ns":{"type":"integer"},
"steps":{"type":"integer"},"outcome":{"type":["string","null"]},"left_world":{},"episode_return":{"type":"number"},
"palette":{"type":"object"},"bodies":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"half":{"type":"array","items":{"type":"number"}}}}},
"target":{"type":"array","items":{"type":"number"}}}}"#;

/// `bge.Step`.
pub const STEP: &str = r#"{"title":"bge.Step","type":"object","properties":{
"episode":{"type":"integer"},"step":{"type":"integer"},"action":{"type":["integer","null"]},
"reward":{"type":"number"},"episode_return":{"type":"number"},"terminated":{"type":"boolean"},
"truncated":{"type":"boolean"},"success":{"type":"boolean"},"failure":{"type":"boolean"},"left_world":{},
"d_gg":{"type":"number"},"d_gt":{"type":"number"},"frames":{"type":"integer"}}}"#;

/// `bge.State`.
pub const STATE: &str = r#"{"title":"bge.State","type":"object","properties":{
"episode":{"type":"integer"},"step":{"type":"integer"},"bodies":{"type":"array","items":{"type":"object",
"properties":{"name":{"type":"string"},"pose":{"type":"array","items":{"type":"number"}},"velocity":{"type":"array","items":{"type":"number"}}}}}}}"#;


/// `foxglove.RawImage` (JSON encoding; `data` is base64).
pub const RAW_IMAGE: &str = concat!(
    r#"{"title":"foxglove.RawImage","type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}}"#,
    r#","frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"encoding":{"type":"string"},"step":{"type":"integer"},"data":{"type":"string","contentEncoding":"base64"}}}"#
);

/// `foxglove.SceneUpdate` (the parts BGE writes: cubes and a cylinder).
pub const SCENE_UPDATE: &str = r#"{"title":"foxglove.SceneUpdate","type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"deletions":{"type":"array","items":{"type":"object"}},
"entities":{"type":"array","items":{"type":"object","properties":{
"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_id":{"type":"string"},"id":{"type":"string"},
"lifetime":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},
"frame_locked":{"type":"boolean"},"metadata":{"type":"array"},"arrows":{"type":"array"},
"cubes":{"type":"array","items":{"type":"object","properties":{"pose":{"type":"object"},"size":{"type":"object"},"color":{"type":"object"}}}},
"spheres":{"type":"array"},
"cylinders":{"type":"array","items":{"type":"object","properties":{"pose":{"type":"object"},"size":{"type":"object"},"bottom_scale":{"type":"number"},"top_scale":{"type":"number"},"color":{"type":"object"}}}},
"lines":{"type":"array"},"triangles":{"type":"array"},"texts":{"type":"array"},"models":{"type":"array"}}}}}}"#;

/// Prepends `{"timestamp":{"sec":S,"nsec":N},` to a message tail.
pub fn with_timestamp(out: &mut String, t: u64, tail: &str) {
    use std::fmt::Write;
    let _ = write!(out, "{{\"timestamp\":{{\"sec\":{},\"nsec\":{}}},", t / 1_000_000_000, t % 1_000_000_000);
    out.push_str(tail);
}

/// The JSON object without its opening brace.
fn tail(v: serde_json::Value) -> String {
    let s = v.to_string();
    s[1..].to_owned()
}

/// A `foxglove.RawImage` for an interleaved 84 × 84 frame, but for its timestamp.
pub fn raw_image_tail(frame: &[u8], channels: usize) -> String {
    tail(serde_json::json!({
        "frame_id": "agent",
        "width": 84,
        "height": 84,
        "encoding": if channels == 1 { "mono8" } else { "rgb8" },
        "step": 84 * channels,
        "data": base64::engine::general_purpose::STANDARD.encode(frame),
    }))
}

fn rgba(c: [u8; 3]) -> serde_json::Value {
    serde_json::json!({"r": c[0] as f64 / 255.0, "g": c[1] as f64 / 255.0, "b": c[2] as f64 / 255.0, "a": 1.0})
}

/// Metres per world pixel in the 3-D scene (100 px = 1 m).
const M: f64 = 0.01;

fn pose(x: f32, y: f32, angle: f32, z: f64) -> serde_json::Value {
    let h = angle as f64 / 2.0;
    serde_json::json!({"position": {"x": x as f64 * M, "y": y as f64 * M, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": h.sin(), "w": h.cos()}})
}

/// A `foxglove.SceneUpdate` of the table seen from above (the table, the target disc,
/// the clutter and goal boxes and the gripper's three parts), but for its timestamp. The
/// entity's own timestamp is left out: it defaults to the message's.
pub fn scene_update_tail(ep: &EpisodeMsg, state: &StateMsg) -> String {
    let pal = &ep.palette;
    let mut cubes = vec![serde_json::json!({
        "pose": pose(400.0, 400.0, 0.0, -0.01), "size": {"x": 8.0, "y": 8.0, "z": 0.01}, "color": rgba(pal.background)
    })];
    for (b, info) in state.bodies.iter().zip(&ep.bodies) {
        let [x, y, a] = b.pose;
        if b.name == "gripper" {
            let (s, c) = a.sin_cos();
            for &(px, py, hx, hy) in &crate::sim::GRIPPER_PARTS {
                let (wx, wy) = (x + c * px - s * py, y + s * px + c * py);
                cubes.push(serde_json::json!({
                    "pose": pose(wx, wy, a, 0.2), "size": {"x": 2.0 * hx as f64 * M, "y": 2.0 * hy as f64 * M, "z": 0.4}, "color": rgba(pal.gripper)
                }));
            }
        } else {
            let colour = if b.name == "goal" { pal.goal } else { pal.clutter };
            cubes.push(serde_json::json!({
                "pose": pose(x, y, a, 0.1), "size": {"x": 2.0 * info.half[0] as f64 * M, "y": 2.0 * info.half[1] as f64 * M, "z": 0.2}, "color": rgba(colour)
            }));
        }
    }
    let [tx, ty, tr] = ep.target;
    let cylinders = vec![serde_json::json!({
        "pose": pose(tx, ty, 0.0, 0.0), "size": {"x": 2.0 * tr as f64 * M, "y": 2.0 * tr as f64 * M, "z": 0.005},
        "bottom_scale": 1.0, "top_scale": 1.0, "color": rgba(pal.target)
    })];
    tail(serde_json::json!({
        "deletions": [],
        "entities": [{
            "frame_id": "world", "id": "table", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": false, "metadata": [], "arrows": [], "cubes": cubes, "spheres": [],
            "cylinders": cylinders, "lines": [], "triangles": [], "texts": [], "models": []
        }]
    }))
}
