//! A model's `bge.*` metadata, read straight from its protobuf.

use super::PolicyError;
use std::path::Path;

/// The `bge.*` metadata of a model (SPEC §10, `models/README.md`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelMeta {
    /// `bge.algo`: ppo, a2c or dqn.
    pub algo: Option<String>,
    /// `bge.obs`, parsed.
    pub obs: Option<ObsMeta>,
    /// `bge.level`.
    pub level: Option<String>,
    /// Every metadata property, as stored.
    pub all: Vec<(String, String)>,
}

/// The `bge.algo` values BGE knows (the Stable-Baselines3 algorithms it runs).
pub const KNOWN_ALGOS: [&str; 3] = ["ppo", "a2c", "dqn"];

/// The observation settings a model was trained with.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct ObsMeta {
    /// `agent_history_len`.
    pub history_len: u32,
    /// `grayscale`.
    pub grayscale: bool,
    /// `transpose`.
    pub transpose: bool,
    /// `agent_act_repeat`.
    pub act_repeat: u32,
}

/// Reads the metadata properties straight from the model's protobuf (tract's ort
/// backend does not expose them), which also tells a non-ONNX file early.
pub fn read_meta(path: &Path, bytes: &[u8]) -> Result<ModelMeta, PolicyError> {
    meta_of(path, &crate::policy::onnx_check::decode(path, bytes)?)
}

/// The `bge.*` metadata of a decoded model.
pub(crate) fn meta_of(path: &Path, m: &crate::policy::onnx_check::pb::ModelProto) -> Result<ModelMeta, PolicyError> {
    let all: Vec<(String, String)> = m.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect();
    let bad = |key: &str, problem: String| PolicyError::Metadata { path: path.to_owned(), key: crate::util::printable(key).into_owned(), problem };
    // A `bge.*` key given twice is ambiguous (which one would the check believe?).
    for (i, (k, _)) in all.iter().enumerate() {
        if k.starts_with("bge.") && all[..i].iter().any(|(earlier, _)| earlier == k) {
            let n = all.iter().filter(|(key, _)| key == k).count();
            return Err(bad(k, format!("given {n} times; each bge.* key may appear once")));
        }
    }
    let get = |k: &str| all.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone());
    if let Some(algo) = get("bge.algo")
        && !KNOWN_ALGOS.contains(&algo.as_str())
    {
        return Err(bad("bge.algo", format!("`{}` is not one of {}", crate::util::printable(&algo), KNOWN_ALGOS.join(", "))));
    }
    let obs = match get("bge.obs") {
        Some(text) => Some(serde_json::from_str::<ObsMeta>(&text).map_err(|e| PolicyError::BadOutput {
            path: path.to_owned(),
            name: "bge.obs".into(),
            problem: format!("metadata is not the expected JSON ({e}): {}", crate::util::printable(&text)),
        })?),
        None => None,
    };
    Ok(ModelMeta { algo: get("bge.algo"), obs, level: get("bge.level"), all })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_not_onnx() {
        let e = read_meta(Path::new("x.onnx"), b"hello, not a model").unwrap_err();
        assert!(matches!(e, PolicyError::NotOnnx { .. }), "{e}");
    }
}
