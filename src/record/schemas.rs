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

/// A `foxglove.RawImage` for an interleaved 84 × 84 frame, but for its timestamp.
pub fn raw_image_tail(frame: &[u8], channels: usize) -> String {
    let encoding = if channels == 1 { "mono8" } else { "rgb8" };
    let mut out = String::with_capacity(frame.len() * 4 / 3 + 96);
    out.push_str(r#""frame_id":"agent","width":84,"height":84,"encoding":""#);
    out.push_str(encoding);
    out.push_str(r#"","step":"#);
    out.push_str(&(84 * channels).to_string());
    out.push_str(r#","data":""#);
    base64::engine::general_purpose::STANDARD.encode_string(frame, &mut out);
    out.push_str("\"}");
    out
}

/// Metres per world pixel in the 3-D scene (100 px = 1 m).
const M: f64 = 0.01;

fn colour(out: &mut String, c: [u8; 3]) {
    use std::fmt::Write;
    let _ = write!(out, r#"{{"r":{},"g":{},"b":{},"a":1}}"#, c[0] as f64 / 255.0, c[1] as f64 / 255.0, c[2] as f64 / 255.0);
}

/// One cube: centre (world px), rotation, size (m), height and colour.
fn cube(out: &mut String, x: f32, y: f32, angle: f32, z: f64, sx: f64, sy: f64, sz: f64, c: [u8; 3]) {
    use std::fmt::Write;
    if !out.ends_with('[') {
        out.push(',');
    }
    let h = angle as f64 / 2.0;
    let _ = write!(
        out,
        r#"{{"pose":{{"position":{{"x":{},"y":{},"z":{}}},"orientation":{{"x":0,"y":0,"z":{},"w":{}}}}},"size":{{"x":{},"y":{},"z":{}}},"color":"#,
        x as f64 * M,
        y as f64 * M,
        z,
        h.sin(),
        h.cos(),
        sx,
        sy,
        sz
    );
    colour(out, c);
    out.push('}');
}

/// A `foxglove.SceneUpdate` of the table seen from above (the table, the target disc,
/// the clutter and goal boxes and the gripper's three parts), but for its timestamp. The
/// entity's own timestamp is left out: it defaults to the message's.
pub fn scene_update_tail(ep: &EpisodeMsg, state: &StateMsg) -> String {
    use std::fmt::Write;
    let pal = &ep.palette;
    let mut out = String::with_capacity(2048);
    out.push_str(r#""deletions":[],"entities":[{"frame_id":"world","id":"table","lifetime":{"sec":0,"nsec":0},"frame_locked":false,"metadata":[],"arrows":[],"cubes":["#);
    cube(&mut out, 400.0, 400.0, 0.0, -0.01, 8.0, 8.0, 0.01, pal.background);
    for (b, info) in state.bodies.iter().zip(&ep.bodies) {
        let [x, y, a] = b.pose;
        if b.name == "gripper" {
            for ([wx, wy, wa], [hx, hy]) in crate::sim::gripper_parts_at(b.pose) {
                cube(&mut out, wx, wy, wa, 0.2, 2.0 * hx as f64 * M, 2.0 * hy as f64 * M, 0.4, pal.gripper);
            }
        } else {
            let c = if b.name == "goal" { pal.goal } else { pal.clutter };
            cube(&mut out, x, y, a, 0.1, 2.0 * info.half[0] as f64 * M, 2.0 * info.half[1] as f64 * M, 0.2, c);
        }
    }
    let [tx, ty, tr] = ep.target;
    let d = 2.0 * tr as f64 * M;
    let _ = write!(
        out,
        r#"],"spheres":[],"cylinders":[{{"pose":{{"position":{{"x":{},"y":{},"z":0}},"orientation":{{"x":0,"y":0,"z":0,"w":1}}}},"size":{{"x":{d},"y":{d},"z":0.005}},"bottom_scale":1,"top_scale":1,"color":"#,
        tx as f64 * M,
        ty as f64 * M
    );
    colour(&mut out, pal.target);
    out.push_str(r#"}],"lines":[],"triangles":[],"texts":[],"models":[]}]}"#);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_written_json_parses() {
        let img: serde_json::Value = serde_json::from_str(&format!("{{{}", raw_image_tail(&[1, 2, 3], 3))).unwrap();
        assert_eq!(img["encoding"], "rgb8");
        assert_eq!(img["data"], "AQID");
        let mut s = String::new();
        with_timestamp(&mut s, 1_500_000_000, &raw_image_tail(&[0; 4], 1));
        let v: serde_json::Value = serde_json::from_str(&s).unwrap();
        assert_eq!(v["timestamp"]["sec"], 1);
        assert_eq!(v["timestamp"]["nsec"], 500_000_000);
    }
}
