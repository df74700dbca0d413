//! A graph's real inputs and outputs, as the runtime reports them, against what pack.json declares.

use super::manifest::{Dim, GraphSpec};

/// One graph's actual IO as the runtime reports it: name, dtype, dims (-1 = dynamic).
#[derive(Debug, Clone, PartialEq)]
pub struct ActualTensor {
    pub name: String,
    pub dtype: String,
    pub dims: Vec<i64>,
}

/// Compares a graph's real inputs/outputs with what pack.json declares, naming the tensor.
pub fn check_graph_io(
    graph: &str,
    spec: &GraphSpec,
    inputs: &[ActualTensor],
    outputs: &[ActualTensor],
) -> std::result::Result<(), String> {
    for (what, declared, actual) in [
        ("input", &spec.inputs, inputs),
        ("output", &spec.outputs, outputs),
    ] {
        let names: Vec<&str> = actual.iter().map(|a| a.name.as_str()).collect();
        for (name, t) in declared {
            let Some(a) = actual.iter().find(|a| &a.name == name) else {
                return Err(format!("graph {graph:?}: pack.json declares {what} {name:?}, but the graph's {what}s are {names:?}"));
            };
            if a.dtype != t.dtype {
                return Err(format!(
                    "graph {graph:?} {what} {name:?}: pack.json says dtype {}, the graph has {}",
                    t.dtype, a.dtype
                ));
            }
            let dims_ok = a.dims.len() == t.shape.len()
                && a.dims.iter().zip(&t.shape).all(|(&d, s)| match s {
                    // A fixed declaration over a dynamic graph dim promises to feed that size.
                    Dim::Fixed(v) => d == *v || d < 0,
                    Dim::Symbolic(_) => d < 0,
                });
            if !dims_ok {
                return Err(format!("graph {graph:?} {what} {name:?}: pack.json says shape {:?}, the graph has {:?} (-1 = dynamic)", t.shape, a.dims));
            }
        }
        if let Some(extra) = actual.iter().find(|a| !declared.contains_key(&a.name)) {
            return Err(format!(
                "graph {graph:?} has {what} {:?} that pack.json does not declare",
                extra.name
            ));
        }
    }
    Ok(())
}
