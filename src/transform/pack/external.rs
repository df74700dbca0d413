//! The files an ONNX graph tells ONNX Runtime to load beside it (external data), read from the
//! graph itself: every initializer, constant and subgraph tensor whose data lives in another
//! file names it in `external_data["location"]`. A pack is pinned only if each such file is
//! one its pack.json hashes, so the pack refuses a graph that names any other.
//!
//! Only the fields that can name a file are declared here; prost skips every other field
//! (weights included) without copying it, so a graph of hundreds of MB is read once, in place.

use std::collections::BTreeSet;

use prost::Message;

#[derive(Clone, PartialEq, Message)]
struct Model {
    #[prost(message, optional, tag = "7")]
    graph: Option<Graph>,
    #[prost(message, repeated, tag = "25")]
    functions: Vec<Function>,
}

#[derive(Clone, PartialEq, Message)]
struct Function {
    #[prost(message, repeated, tag = "7")]
    node: Vec<Node>,
}

#[derive(Clone, PartialEq, Message)]
struct Graph {
    #[prost(message, repeated, tag = "1")]
    node: Vec<Node>,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<Tensor>,
    #[prost(message, repeated, tag = "15")]
    sparse_initializer: Vec<Sparse>,
}

#[derive(Clone, PartialEq, Message)]
struct Node {
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<Attribute>,
}

#[derive(Clone, PartialEq, Message)]
struct Attribute {
    #[prost(message, optional, tag = "5")]
    t: Option<Tensor>,
    #[prost(message, optional, tag = "6")]
    g: Option<Graph>,
    #[prost(message, repeated, tag = "10")]
    tensors: Vec<Tensor>,
    #[prost(message, repeated, tag = "11")]
    graphs: Vec<Graph>,
    #[prost(message, optional, tag = "22")]
    sparse_tensor: Option<Sparse>,
    #[prost(message, repeated, tag = "23")]
    sparse_tensors: Vec<Sparse>,
}

#[derive(Clone, PartialEq, Message)]
struct Sparse {
    #[prost(message, optional, tag = "1")]
    values: Option<Tensor>,
    #[prost(message, optional, tag = "2")]
    indices: Option<Tensor>,
}

#[derive(Clone, PartialEq, Message)]
struct Tensor {
    #[prost(message, repeated, tag = "13")]
    external_data: Vec<Entry>,
    /// 1 = EXTERNAL.
    #[prost(int32, tag = "14")]
    data_location: i32,
}

#[derive(Clone, PartialEq, Message)]
struct Entry {
    #[prost(string, tag = "1")]
    key: String,
    #[prost(string, tag = "2")]
    value: String,
}

/// Deepest nesting of subgraphs followed: ONNX Runtime's own parser stops at 100 levels.
const MAX_DEPTH: usize = 100;

/// Every file a serialized ONNX model names as external data, as written in the graph.
pub fn external_locations(model: &[u8]) -> Result<BTreeSet<String>, String> {
    let m = Model::decode(model).map_err(|e| format!("not an ONNX model: {e}"))?;
    let mut out = BTreeSet::new();
    if let Some(g) = &m.graph {
        graph(g, 0, &mut out)?;
    }
    for f in &m.functions {
        nodes(&f.node, 0, &mut out)?;
    }
    Ok(out)
}

fn graph(g: &Graph, depth: usize, out: &mut BTreeSet<String>) -> Result<(), String> {
    if depth > MAX_DEPTH {
        return Err(format!("subgraphs nested deeper than {MAX_DEPTH}"));
    }
    g.initializer.iter().for_each(|t| tensor(t, out));
    g.sparse_initializer.iter().for_each(|s| sparse(s, out));
    nodes(&g.node, depth, out)
}

fn nodes(ns: &[Node], depth: usize, out: &mut BTreeSet<String>) -> Result<(), String> {
    for a in ns.iter().flat_map(|n| &n.attribute) {
        a.t.iter().chain(&a.tensors).for_each(|t| tensor(t, out));
        a.sparse_tensor
            .iter()
            .chain(&a.sparse_tensors)
            .for_each(|s| sparse(s, out));
        for g in a.g.iter().chain(&a.graphs) {
            graph(g, depth + 1, out)?;
        }
    }
    Ok(())
}

fn sparse(s: &Sparse, out: &mut BTreeSet<String>) {
    s.values
        .iter()
        .chain(&s.indices)
        .for_each(|t| tensor(t, out));
}

fn tensor(t: &Tensor, out: &mut BTreeSet<String>) {
    // ONNX Runtime reads `location` whenever a tensor carries external_data entries,
    // whatever data_location says; both are taken so neither form slips through.
    let location = t.external_data.iter().find(|e| e.key == "location");
    match location {
        Some(e) => {
            out.insert(e.value.clone());
        }
        None if t.data_location == 1 => {
            out.insert(String::new());
        }
        None => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn external(location: &str) -> Tensor {
        Tensor {
            external_data: vec![
                Entry {
                    key: "location".into(),
                    value: location.into(),
                },
                Entry {
                    key: "offset".into(),
                    value: "0".into(),
                },
            ],
            data_location: 1,
        }
    }

    #[test]
    fn every_place_a_tensor_can_name_a_file_is_found() {
        let inner = Graph {
            node: vec![],
            initializer: vec![external("deep.bin")],
            sparse_initializer: vec![],
        };
        let m = Model {
            graph: Some(Graph {
                node: vec![Node {
                    attribute: vec![Attribute {
                        t: Some(external("const.bin")),
                        g: Some(inner),
                        tensors: vec![],
                        graphs: vec![],
                        sparse_tensor: Some(Sparse {
                            values: Some(external("sparse.bin")),
                            indices: None,
                        }),
                        sparse_tensors: vec![],
                    }],
                }],
                initializer: vec![
                    external("weights.bin"),
                    Tensor {
                        external_data: vec![],
                        data_location: 0,
                    },
                ],
                sparse_initializer: vec![],
            }),
            functions: vec![],
        };
        let found = external_locations(&m.encode_to_vec()).unwrap();
        let want: BTreeSet<String> = ["const.bin", "deep.bin", "sparse.bin", "weights.bin"]
            .into_iter()
            .map(String::from)
            .collect();
        assert_eq!(found, want);
        assert!(external_locations(b"\xff\xff\xff").is_err());
    }

    #[test]
    fn the_shipped_graphs_name_no_external_file() {
        let g = std::fs::read(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("pipelines/reference/reference.onnx"),
        )
        .unwrap();
        assert!(external_locations(&g).unwrap().is_empty());
    }
}
