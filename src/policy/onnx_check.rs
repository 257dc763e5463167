//! The model check that runs before a backend sees the file. ONNX Runtime refuses bad
//! models with clean errors, but tract, the pure-Rust backend, panics on some valid and
//! some hostile graphs (an output type it lacks, rank and stride edge cases, a huge
//! constant, an out-of-range gather, a huge tile), and a panic inside it cannot unwind
//! through ort's C interface: it aborts the process. So the graph is read here from its
//! protobuf and held to what a policy network needs: the operators of MLP and CNN
//! policies (what Stable-Baselines3 exports, with room for common variants), tensors of
//! bounded rank and size held inside the file, small convolution windows, and no
//! subgraphs. A model outside that is refused with the reason; everything inside it is
//! what the shipped and the test models use.

use super::PolicyError;
use std::path::Path;

/// The operators a policy may use (default ONNX domain).
pub const ALLOWED_OPS: &[&str] = &[
    "Add",
    "ArgMax",
    "AveragePool",
    "BatchNormalization",
    "Cast",
    "Clip",
    "Concat",
    "Constant",
    "Conv",
    "Div",
    "Elu",
    "Flatten",
    "Gemm",
    "GlobalAveragePool",
    "Identity",
    "LeakyRelu",
    "LogSoftmax",
    "MatMul",
    "Max",
    "MaxPool",
    "Min",
    "Mul",
    "ReduceMax",
    "ReduceMean",
    "ReduceSum",
    "Relu",
    "Reshape",
    "Sigmoid",
    "Softmax",
    "Squeeze",
    "Sub",
    "Tanh",
    "Transpose",
    "Unsqueeze",
];
/// Nodes in the graph.
pub const MAX_NODES: usize = 10_000;
/// Rank of any tensor (initialisers, constants, inputs, outputs).
pub const MAX_RANK: usize = 8;
/// Elements of any intermediate tensor for one observation (16 Mi: 64 MiB of float32),
/// from the shapes propagated through the graph.
pub const MAX_ACTIVATION_ELEMENTS: u64 = 1 << 24;
/// Elements in any one initialiser or constant (64 Mi: 256 MiB of float32).
pub const MAX_TENSOR_ELEMENTS: u64 = 1 << 26;
/// Convolution and pooling windows, strides, dilations and pads, per axis.
pub const MAX_WINDOW: i64 = 32;

/// The ONNX element types a policy's tensors may have: float, uint8, int8, int32, int64,
/// bool, float16, double.
const ALLOWED_TYPES: &[i32] = &[1, 2, 3, 6, 7, 9, 10, 11];

pub(crate) mod pb {
    //! The parts of onnx.proto that BGE reads (the metadata, and what the check needs);
    //! prost skips the rest.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ModelProto {
        #[prost(int64, tag = "1")]
        pub ir_version: i64,
        #[prost(message, optional, tag = "7")]
        pub graph: Option<GraphProto>,
        #[prost(message, repeated, tag = "14")]
        pub metadata_props: Vec<StringStringEntryProto>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct StringStringEntryProto {
        #[prost(string, tag = "1")]
        pub key: String,
        #[prost(string, tag = "2")]
        pub value: String,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct GraphProto {
        #[prost(message, repeated, tag = "1")]
        pub node: Vec<NodeProto>,
        #[prost(message, repeated, tag = "5")]
        pub initializer: Vec<TensorProto>,
        #[prost(message, repeated, tag = "11")]
        pub input: Vec<ValueInfoProto>,
        #[prost(message, repeated, tag = "12")]
        pub output: Vec<ValueInfoProto>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct NodeProto {
        #[prost(string, repeated, tag = "1")]
        pub input: Vec<String>,
        #[prost(string, repeated, tag = "2")]
        pub output: Vec<String>,
        #[prost(string, tag = "4")]
        pub op_type: String,
        #[prost(string, tag = "3")]
        pub name: String,
        #[prost(message, repeated, tag = "5")]
        pub attribute: Vec<AttributeProto>,
        #[prost(string, tag = "7")]
        pub domain: String,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct AttributeProto {
        #[prost(string, tag = "1")]
        pub name: String,
        #[prost(int64, tag = "3")]
        pub i: i64,
        #[prost(bytes = "vec", tag = "4")]
        pub s: Vec<u8>,
        #[prost(message, optional, tag = "5")]
        pub t: Option<TensorProto>,
        #[prost(message, optional, tag = "6")]
        pub g: Option<GraphProto>,
        #[prost(int64, repeated, tag = "8")]
        pub ints: Vec<i64>,
        #[prost(message, repeated, tag = "10")]
        pub tensors: Vec<TensorProto>,
        #[prost(message, repeated, tag = "11")]
        pub graphs: Vec<GraphProto>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorProto {
        #[prost(int64, repeated, tag = "1")]
        pub dims: Vec<i64>,
        #[prost(int32, tag = "2")]
        pub data_type: i32,
        #[prost(int64, repeated, tag = "7")]
        pub int64_data: Vec<i64>,
        #[prost(string, tag = "8")]
        pub name: String,
        #[prost(bytes = "vec", tag = "9")]
        pub raw_data: Vec<u8>,
        #[prost(int32, tag = "14")]
        pub data_location: i32,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ValueInfoProto {
        #[prost(string, tag = "1")]
        pub name: String,
        #[prost(message, optional, tag = "2")]
        pub r#type: Option<TypeProto>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TypeProto {
        #[prost(message, optional, tag = "1")]
        pub tensor_type: Option<TypeTensor>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TypeTensor {
        #[prost(int32, tag = "1")]
        pub elem_type: i32,
        #[prost(message, optional, tag = "2")]
        pub shape: Option<TensorShapeProto>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorShapeProto {
        #[prost(message, repeated, tag = "1")]
        pub dim: Vec<Dimension>,
    }
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Dimension {
        #[prost(int64, tag = "1")]
        pub dim_value: i64,
        #[prost(string, tag = "2")]
        pub dim_param: String,
    }
}

/// Decodes a model file's protobuf; a file that is not ONNX (or is truncated) is an error.
pub fn decode(path: &Path, bytes: &[u8]) -> Result<pb::ModelProto, PolicyError> {
    use prost::Message;
    let not = |message: String| PolicyError::NotOnnx { path: path.to_owned(), message, cause: None };
    if bytes.is_empty() {
        return Err(not("the file is empty".into()));
    }
    let m = pb::ModelProto::decode(bytes).map_err(|e| PolicyError::NotOnnx {
        path: path.to_owned(),
        message: format!("protobuf: {e}; is the file truncated?"),
        cause: Some(std::sync::Arc::new(e)),
    })?;
    if m.ir_version <= 0 {
        return Err(not("no ONNX IR version".into()));
    }
    Ok(m)
}

/// Checks a model file's graph against what a policy needs: [`decode`], then
/// [`check_model`].
pub fn check_graph(path: &Path, bytes: &[u8]) -> Result<(), PolicyError> {
    check_model(path, &decode(path, bytes)?)
}

/// Checks a decoded model's graph against what a policy needs (see the module doc); the
/// error names the node or tensor and the problem.
pub fn check_model(path: &Path, m: &pb::ModelProto) -> Result<(), PolicyError> {
    let refuse = |problem: String| PolicyError::Refused { path: path.to_owned(), problem };
    let g = m.graph.as_ref().ok_or_else(|| refuse("the model has no graph".into()))?;
    if g.node.len() > MAX_NODES {
        return Err(refuse(format!("{} nodes, more than the limit of {MAX_NODES}", g.node.len())));
    }
    for t in &g.initializer {
        check_tensor(&t.name, t).map_err(&refuse)?;
    }
    // Graph inputs are uint8 or float observations (initialisers, whose types were checked
    // above, may be listed as inputs too, in old exports); outputs are float (logits,
    // Q-values, values) or int64 (actions): tract panicked converting a type it lacks.
    let stored: std::collections::HashSet<&str> = g.initializer.iter().map(|t| t.name.as_str()).collect();
    let inputs = g.input.iter().filter(|v| !stored.contains(v.name.as_str())).map(|v| (v, &[1, 2][..]));
    for (v, allowed) in inputs.chain(g.output.iter().map(|v| (v, &[1, 7][..]))) {
        if let Some(t) = v.r#type.as_ref().and_then(|t| t.tensor_type.as_ref()) {
            if !allowed.contains(&t.elem_type) {
                return Err(refuse(format!("`{}` has ONNX element type {} (allowed here: {allowed:?})", v.name, t.elem_type)));
            }
            if let Some(s) = &t.shape {
                if s.dim.len() > MAX_RANK {
                    return Err(refuse(format!("`{}` has rank {}, more than {MAX_RANK}", v.name, s.dim.len())));
                }
                if s.dim.iter().any(|d| d.dim_value < 0 || d.dim_value > MAX_TENSOR_ELEMENTS as i64) {
                    return Err(refuse(format!("`{}` has an extent outside 0..={MAX_TENSOR_ELEMENTS}", v.name)));
                }
            }
        } else {
            return Err(refuse(format!("`{}` is not a tensor", v.name)));
        }
    }
    for (k, n) in g.node.iter().enumerate() {
        let label = if n.name.is_empty() { format!("node {k} ({})", n.op_type) } else { format!("node `{}` ({})", n.name, n.op_type) };
        if !(n.domain.is_empty() || n.domain == "ai.onnx") || !ALLOWED_OPS.contains(&n.op_type.as_str()) {
            let op = if n.domain.is_empty() { n.op_type.clone() } else { format!("{}::{}", n.domain, n.op_type) };
            return Err(refuse(format!("{label}: operator {op} is not one a policy network uses (allowed: {})", ALLOWED_OPS.join(", "))));
        }
        for a in &n.attribute {
            if a.g.is_some() || !a.graphs.is_empty() {
                return Err(refuse(format!("{label}: attribute `{}` holds a subgraph", a.name)));
            }
            for t in a.t.iter().chain(&a.tensors) {
                check_tensor(&format!("{label} attribute `{}`", a.name), t).map_err(&refuse)?;
            }
            let windowed = matches!(n.op_type.as_str(), "Conv" | "MaxPool" | "AveragePool");
            if windowed && matches!(a.name.as_str(), "kernel_shape" | "strides" | "dilations" | "pads") {
                let lo = if a.name == "pads" { 0 } else { 1 };
                if a.ints.len() > 2 * MAX_RANK || a.ints.iter().any(|&v| !(lo..=MAX_WINDOW).contains(&v)) {
                    return Err(refuse(format!("{label}: `{}` = {:?} (each must lie in {lo}..={MAX_WINDOW})", a.name, a.ints)));
                }
            }
            if n.op_type == "Conv" && a.name == "group" && !(1..=4096).contains(&a.i) {
                return Err(refuse(format!("{label}: group = {} (must lie in 1..=4096)", a.i)));
            }
        }
    }
    bound_activations(g).map_err(refuse)
}

/// A tensor's shape, batch extents taken as 1.
type Shape = Vec<u64>;

/// Propagates shapes through the graph (one observation: symbolic extents are 1) and
/// refuses any intermediate tensor larger than [`MAX_ACTIVATION_ELEMENTS`]: a wide
/// convolution or a broadcast against a big constant would otherwise allocate without
/// bound inside the backend. Every allowed operator is covered; a shape it cannot work out
/// (a reshape to a computed shape, say) is refused rather than guessed.
fn bound_activations(g: &pb::GraphProto) -> Result<(), String> {
    use std::collections::HashMap;
    let mut shapes: HashMap<&str, Shape> = HashMap::new();
    let mut values: HashMap<&str, Vec<i64>> = HashMap::new();
    let ints = |t: &pb::TensorProto| -> Vec<i64> {
        if t.data_type != 7 {
            return Vec::new();
        }
        if t.raw_data.is_empty() {
            t.int64_data.clone()
        } else {
            t.raw_data.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect()
        }
    };
    for t in &g.initializer {
        shapes.insert(&t.name, t.dims.iter().map(|&d| d.max(0) as u64).collect());
        values.insert(&t.name, ints(t));
    }
    for v in &g.input {
        if shapes.contains_key(v.name.as_str()) {
            continue;
        }
        let dims = v.r#type.as_ref().and_then(|t| t.tensor_type.as_ref()).and_then(|t| t.shape.as_ref());
        let Some(dims) = dims else { return Err(format!("input `{}` has no shape", v.name)) };
        shapes.insert(&v.name, dims.dim.iter().map(|d| if d.dim_value > 0 { d.dim_value as u64 } else { 1 }).collect());
    }
    let volume = |s: &Shape| s.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
    for (k, n) in g.node.iter().enumerate() {
        let label = format!("node {k} ({})", n.op_type);
        let attr = |name: &str| n.attribute.iter().find(|a| a.name == name);
        let int_attr = |name: &str, default: i64| attr(name).map_or(default, |a| a.i);
        let input = |i: usize| -> Result<&Shape, String> {
            let name = n.input.get(i).ok_or_else(|| format!("{label}: input {i} is missing"))?;
            shapes.get(name.as_str()).ok_or_else(|| format!("{label}: input `{name}` is produced by nothing before it"))
        };
        let axis = |a: i64, rank: usize| -> Result<usize, String> {
            let r = rank as i64;
            let a = if a < 0 { a + r } else { a };
            if (0..r.max(1)).contains(&a) { Ok(a as usize) } else { Err(format!("{label}: axis {a} for rank {rank}")) }
        };
        // Axes from the attribute (older opsets) or the second input (newer ones).
        let axes_of = |k: usize| -> Option<Vec<i64>> {
            attr("axes").map(|a| a.ints.clone()).or_else(|| n.input.get(k).filter(|s| !s.is_empty()).and_then(|s| values.get(s.as_str()).cloned()))
        };
        let out: Shape = match n.op_type.as_str() {
            "Identity" | "Cast" | "Relu" | "Sigmoid" | "Tanh" | "LeakyRelu" | "Elu" | "Clip" | "Softmax" | "LogSoftmax" | "BatchNormalization" => {
                input(0)?.clone()
            }
            "Add" | "Sub" | "Mul" | "Div" | "Max" | "Min" => {
                let mut out: Shape = Vec::new();
                for i in 0..n.input.len() {
                    let s = input(i)?;
                    let rank = out.len().max(s.len());
                    let mut b = vec![1u64; rank];
                    for j in 0..rank {
                        let x = if j + out.len() >= rank { out[j + out.len() - rank] } else { 1 };
                        let y = if j + s.len() >= rank { s[j + s.len() - rank] } else { 1 };
                        b[j] = if x == y || y == 1 {
                            x
                        } else if x == 1 {
                            y
                        } else {
                            return Err(format!("{label}: shapes {out:?} and {s:?} do not broadcast"));
                        };
                    }
                    out = b;
                }
                out
            }
            "Conv" | "MaxPool" | "AveragePool" => {
                let x = input(0)?;
                if x.len() < 3 {
                    return Err(format!("{label}: input of rank {}", x.len()));
                }
                let spatial = x.len() - 2;
                let (channels, kernel) = if n.op_type == "Conv" {
                    let w = input(1)?;
                    if w.len() != x.len() {
                        return Err(format!("{label}: weights of rank {} for input of rank {}", w.len(), x.len()));
                    }
                    (w[0], w[2..].to_vec())
                } else {
                    (x[1], attr("kernel_shape").map(|a| a.ints.iter().map(|&v| v.max(1) as u64).collect()).unwrap_or_default())
                };
                if kernel.len() != spatial {
                    return Err(format!("{label}: a kernel of {} extents for {spatial} spatial axes", kernel.len()));
                }
                // Each window attribute, when given, has one value per spatial axis (pads
                // two): tract aborted on a `pads` of three values for two axes.
                let list = |name: &str, default: u64, len: usize| -> Result<Vec<u64>, String> {
                    match attr(name) {
                        Some(a) if a.ints.len() == len => Ok(a.ints.iter().map(|&v| v.max(0) as u64).collect()),
                        Some(a) => Err(format!("{label}: `{name}` has {} values for {spatial} spatial axes ({len} expected)", a.ints.len())),
                        None => Ok(vec![default; len]),
                    }
                };
                if let Some(k) = attr("kernel_shape").filter(|a| a.ints.len() != spatial) {
                    return Err(format!("{label}: `kernel_shape` has {} values for {spatial} spatial axes", k.ints.len()));
                }
                let strides = list("strides", 1, spatial)?;
                let dilations = list("dilations", 1, spatial)?;
                let pads = list("pads", 0, 2 * spatial)?;
                let auto_pad = attr("auto_pad").map(|a| String::from_utf8_lossy(&a.s).into_owned()).unwrap_or_default();
                let ceil = int_attr("ceil_mode", 0) != 0;
                let mut out = vec![x[0], channels];
                for i in 0..spatial {
                    let stride = strides[i].max(1);
                    if auto_pad.starts_with("SAME") {
                        out.push(x[2 + i].div_ceil(stride));
                        continue;
                    }
                    let reach = dilations[i].max(1) * (kernel[i].max(1) - 1) + 1;
                    let padded = x[2 + i] + if auto_pad == "VALID" { 0 } else { pads[i] + pads[i + spatial] };
                    if padded < reach {
                        return Err(format!("{label}: the window ({reach}) is larger than the padded input ({padded})"));
                    }
                    out.push(if ceil { (padded - reach).div_ceil(stride) } else { (padded - reach) / stride } + 1);
                }
                out
            }
            "GlobalAveragePool" => {
                let x = input(0)?;
                x.iter().enumerate().map(|(i, &d)| if i < 2 { d } else { 1 }).collect()
            }
            "Flatten" => {
                let x = input(0)?;
                let a = axis(int_attr("axis", 1), x.len() + 1)?;
                vec![x[..a].iter().product(), x[a..].iter().product()]
            }
            "Reshape" => {
                let x = input(0)?;
                let total = volume(x).ok_or_else(|| format!("{label}: input too large"))?;
                let want = n
                    .input
                    .get(1)
                    .and_then(|s| values.get(s.as_str()))
                    .filter(|v| !v.is_empty())
                    .ok_or_else(|| format!("{label}: the target shape is not a constant"))?;
                let mut out: Shape = Vec::new();
                let mut infer = None;
                for (i, &d) in want.iter().enumerate() {
                    match d {
                        -1 if infer.is_none() => {
                            infer = Some(i);
                            out.push(1);
                        }
                        0 if int_attr("allowzero", 0) == 0 => out.push(*x.get(i).ok_or_else(|| format!("{label}: 0 copies a missing axis"))?),
                        d if d >= 0 => out.push(d as u64),
                        _ => return Err(format!("{label}: target shape {want:?}")),
                    }
                }
                let known = volume(&out).ok_or_else(|| format!("{label}: target shape {want:?} too large"))?;
                if let Some(i) = infer {
                    if known == 0 || total % known != 0 {
                        return Err(format!("{label}: {total} elements do not reshape to {want:?}"));
                    }
                    out[i] = total / known;
                } else if known != total {
                    return Err(format!("{label}: {total} elements do not reshape to {want:?}"));
                }
                out
            }
            "Gemm" => {
                let (a, b) = (input(0)?, input(1)?);
                if a.len() != 2 || b.len() != 2 {
                    return Err(format!("{label}: operands of rank {} and {}", a.len(), b.len()));
                }
                let m = if int_attr("transA", 0) != 0 { a[1] } else { a[0] };
                let nn = if int_attr("transB", 0) != 0 { b[0] } else { b[1] };
                vec![m, nn]
            }
            "MatMul" => {
                let (a, b) = (input(0)?, input(1)?);
                if a.is_empty() || b.is_empty() {
                    return Err(format!("{label}: a scalar operand"));
                }
                let rows = if a.len() >= 2 { Some(a[a.len() - 2]) } else { None };
                let cols = if b.len() >= 2 { Some(b[b.len() - 1]) } else { None };
                let batch_a = &a[..a.len().saturating_sub(2)];
                let batch_b = &b[..b.len().saturating_sub(2)];
                let mut out: Shape = if batch_a.len() >= batch_b.len() { batch_a.to_vec() } else { batch_b.to_vec() };
                let (la, lb, lo) = (batch_a.len(), batch_b.len(), out.len());
                for j in 0..lo {
                    let x = if j + la >= lo { batch_a[j + la - lo] } else { 1 };
                    let y = if j + lb >= lo { batch_b[j + lb - lo] } else { 1 };
                    out[j] = x.max(y);
                }
                out.extend(rows);
                out.extend(cols);
                out
            }
            "Transpose" => {
                let x = input(0)?;
                match attr("perm") {
                    Some(p) if p.ints.len() == x.len() => p.ints.iter().map(|&i| axis(i, x.len()).map(|i| x[i])).collect::<Result<_, _>>()?,
                    Some(p) => return Err(format!("{label}: perm {:?} for rank {}", p.ints, x.len())),
                    None => x.iter().rev().copied().collect(),
                }
            }
            "Squeeze" => {
                let x = input(0)?;
                match axes_of(1) {
                    Some(ax) => {
                        let ax: Vec<usize> = ax.iter().map(|&a| axis(a, x.len())).collect::<Result<_, _>>()?;
                        x.iter().enumerate().filter(|(i, _)| !ax.contains(i)).map(|(_, &d)| d).collect()
                    }
                    None => x.iter().copied().filter(|&d| d != 1).collect(),
                }
            }
            "Unsqueeze" => {
                let x = input(0)?;
                let ax = axes_of(1).ok_or_else(|| format!("{label}: axes are not a constant"))?;
                let rank = x.len() + ax.len();
                let ax: Vec<usize> = ax.iter().map(|&a| axis(a, rank)).collect::<Result<_, _>>()?;
                let mut it = x.iter();
                (0..rank).map(|i| if ax.contains(&i) { 1 } else { it.next().copied().unwrap_or(1) }).collect()
            }
            "Concat" => {
                let first = input(0)?.clone();
                let a = axis(int_attr("axis", 0), first.len())?;
                let mut out = first;
                for i in 1..n.input.len() {
                    let s = input(i)?;
                    if s.len() != out.len() {
                        return Err(format!("{label}: inputs of rank {} and {}", out.len(), s.len()));
                    }
                    out[a] = out[a].saturating_add(s[a]);
                }
                out
            }
            "ReduceMax" | "ReduceMean" | "ReduceSum" | "ArgMax" => {
                let x = input(0)?;
                let keep = int_attr("keepdims", 1) != 0;
                let ax: Vec<usize> = if n.op_type == "ArgMax" {
                    vec![axis(int_attr("axis", 0), x.len())?]
                } else {
                    match axes_of(1) {
                        Some(ax) if !ax.is_empty() => ax.iter().map(|&a| axis(a, x.len())).collect::<Result<_, _>>()?,
                        _ => (0..x.len()).collect(),
                    }
                };
                x.iter().enumerate().filter_map(|(i, &d)| if ax.contains(&i) { keep.then_some(1) } else { Some(d) }).collect()
            }
            "Constant" => {
                let t = attr("value").and_then(|a| a.t.as_ref()).ok_or_else(|| format!("{label}: no tensor `value`"))?;
                if let Some(o) = n.output.first() {
                    values.insert(o, ints(t));
                }
                t.dims.iter().map(|&d| d.max(0) as u64).collect()
            }
            other => return Err(format!("{label}: no shape rule for {other}")),
        };
        match volume(&out) {
            Some(v) if v <= MAX_ACTIVATION_ELEMENTS => {}
            _ => return Err(format!("{label}: its output {out:?} would hold more than {MAX_ACTIVATION_ELEMENTS} elements per observation")),
        }
        for o in &n.output {
            shapes.insert(o, out.clone());
        }
    }
    // A graph output nothing produces (tract aborted on one the fuzzer made by renaming a
    // node's output).
    if let Some(o) = g.output.iter().find(|o| !shapes.contains_key(o.name.as_str())) {
        return Err(format!("output `{}` is produced by no node", o.name));
    }
    Ok(())
}

/// One stored tensor: a known element type, bounded rank and size, data inside the file
/// and as long as its shape says when it is raw.
fn check_tensor(what: &str, t: &pb::TensorProto) -> Result<(), String> {
    if t.data_location != 0 {
        return Err(format!("`{what}`: its data is stored outside the model file"));
    }
    if !ALLOWED_TYPES.contains(&t.data_type) {
        return Err(format!("`{what}`: element type {} (allowed: {ALLOWED_TYPES:?})", t.data_type));
    }
    if t.dims.len() > MAX_RANK {
        return Err(format!("`{what}`: rank {}, more than {MAX_RANK}", t.dims.len()));
    }
    let elements = t.dims.iter().try_fold(1u64, |acc, &d| u64::try_from(d).ok().and_then(|d| acc.checked_mul(d)));
    let Some(elements) = elements.filter(|&e| e <= MAX_TENSOR_ELEMENTS) else {
        return Err(format!("`{what}`: shape {:?} is negative or holds more than {MAX_TENSOR_ELEMENTS} elements", t.dims));
    };
    if !t.raw_data.is_empty() {
        let size: u64 = match t.data_type {
            2 | 3 | 9 => 1,
            10 => 2,
            1 | 6 => 4,
            _ => 8,
        };
        if t.raw_data.len() as u64 != elements * size {
            return Err(format!("`{what}`: {} bytes of data for shape {:?} ({} expected)", t.raw_data.len(), t.dims, elements * size));
        }
    }
    Ok(())
}
