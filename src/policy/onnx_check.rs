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
    "Add", "ArgMax", "AveragePool", "BatchNormalization", "Cast", "Clip", "Concat", "Constant", "Conv", "Div", "Elu", "Flatten", "Gemm",
    "GlobalAveragePool", "Identity", "LeakyRelu", "LogSoftmax", "MatMul", "Max", "MaxPool", "Min", "Mul", "ReduceMax", "ReduceMean",
    "ReduceSum", "Relu", "Reshape", "Sigmoid", "Softmax", "Squeeze", "Sub", "Tanh", "Transpose", "Unsqueeze",
];
/// Nodes in the graph.
pub const MAX_NODES: usize = 10_000;
/// Rank of any tensor (initialisers, constants, inputs, outputs).
pub const MAX_RANK: usize = 8;
/// Elements in any one initialiser or constant (64 Mi: 256 MiB of float32).
pub const MAX_TENSOR_ELEMENTS: u64 = 1 << 26;
/// Convolution and pooling windows, strides, dilations and pads, per axis.
pub const MAX_WINDOW: i64 = 32;

/// The ONNX element types a policy's tensors may have: float, uint8, int8, int32, int64,
/// bool, float16, double.
const ALLOWED_TYPES: &[i32] = &[1, 2, 3, 6, 7, 9, 10, 11];

mod pb {
    //! The parts of onnx.proto the check reads; prost skips the rest.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ModelProto {
        #[prost(message, optional, tag = "7")]
        pub graph: Option<GraphProto>,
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

/// Checks a model's graph against what a policy needs (see the module doc); the error
/// names the node or tensor and the problem.
pub fn check_graph(path: &Path, bytes: &[u8]) -> Result<(), PolicyError> {
    use prost::Message;
    let refuse = |problem: String| PolicyError::Refused { path: path.to_owned(), problem };
    let m = pb::ModelProto::decode(bytes).map_err(|e| PolicyError::NotOnnx { path: path.to_owned(), message: format!("protobuf: {e}") })?;
    let g = m.graph.ok_or_else(|| refuse("the model has no graph".into()))?;
    if g.node.len() > MAX_NODES {
        return Err(refuse(format!("{} nodes, more than the limit of {MAX_NODES}", g.node.len())));
    }
    for t in &g.initializer {
        check_tensor(&t.name, t).map_err(&refuse)?;
    }
    // Graph inputs are uint8 or float observations (initialisers may be listed as inputs
    // too, in old exports); outputs are float (logits, Q-values, values) or int64 (actions).
    let inputs = g.input.iter().map(|v| (v, &[1, 2, 3, 6, 7, 9, 10, 11][..]));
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
