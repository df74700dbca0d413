//! The sampling loop of an iterative pack: encode once, then Euler steps of a velocity (flow
//! matching) or DPM-Solver++ steps of a noise prediction (diffusion), with guidance, decode.

use std::borrow::Cow;
use std::collections::BTreeMap;

use super::inputs::Named;
use super::*;
use crate::measure::CpuTimer;
use crate::transform::pack::{PackManifest, Uncond};
use ort::session::{Session, SessionInputValue};
use ort::value::Tensor;

/// The sessions of an iterative pack, in the order a window runs them.
pub(super) struct Iterative {
    /// Run once per window on the video and text inputs (version 1: the one `encoder`).
    pub(super) encoders: Vec<(String, Session)>,
    /// Features → conditions, once per window (version 2).
    pub(super) conditioner: Option<Session>,
    pub(super) velocity: Session,
    pub(super) decoder: Session,
    /// The unconditional conditions of one row, by window length: they depend on the pack
    /// alone, so they are computed once and reused by every window, step and episode.
    pub(super) uncond: BTreeMap<usize, Vec<Named>>,
}

type Inputs<'a> = Vec<(Cow<'a, str>, SessionInputValue<'a>)>;

/// Every output of a run, by name, as owned tensors.
fn outputs(out: &ort::session::SessionOutputs, names: &[String]) -> Result<Vec<Named>, SynthError> {
    names
        .iter()
        .map(|name| {
            let (shape, data) = out[name.as_str()]
                .try_extract_tensor::<f32>()
                .map_err(model_err)?;
            Ok((name.clone(), shape.iter().copied().collect(), data.to_vec()))
        })
        .collect()
}

fn tensor_inputs(named: &[Named]) -> Result<Inputs<'static>, SynthError> {
    named
        .iter()
        .map(|(name, shape, data)| {
            Ok((
                Cow::from(name.clone()),
                Tensor::from_array((shape.clone(), data.clone()))
                    .map_err(model_err)?
                    .into(),
            ))
        })
        .collect()
}

fn output_names(s: &Session) -> Vec<String> {
    s.outputs().iter().map(|o| o.name().to_string()).collect()
}

impl Iterative {
    /// The features of this batch: each encoder run on the inputs it declares.
    fn encode(
        &mut self,
        m: &PackManifest,
        mut inputs: Inputs<'_>,
        times: &mut StageTimes,
    ) -> Result<Vec<Named>, SynthError> {
        let mut features = Vec::new();
        for (name, session) in &mut self.encoders {
            // A unit encoder's features come gathered (`units`).
            if iterative(m)?.units.contains_key(name.as_str()) {
                continue;
            }
            let wanted: Vec<String> = session
                .inputs()
                .iter()
                .map(|i| i.name().to_string())
                .collect();
            let (mine, rest): (Inputs, Inputs) = inputs
                .into_iter()
                .partition(|(n, _)| wanted.iter().any(|w| w == n.as_ref()));
            inputs = rest;
            if mine.len() != wanted.len() {
                return Err(SynthError::Model(format!(
                    "encoder {name:?} reads {wanted:?}; the batch has only {} of them",
                    mine.len()
                )));
            }
            let names = output_names(session);
            let started = CpuTimer::start();
            let out = session.run(mine).map_err(model_err)?;
            times.model_s += started.secs();
            features.extend(outputs(&out, &names)?);
        }
        Ok(features)
    }

    /// Features → conditions (in the order pack.json lists them).
    fn condition(
        &mut self,
        m: &PackManifest,
        features: Vec<Named>,
        times: &mut StageTimes,
    ) -> Result<Vec<Named>, SynthError> {
        let it = iterative(m)?;
        let conds = match &mut self.conditioner {
            Some(c) => {
                let started = CpuTimer::start();
                let out = c.run(tensor_inputs(&features)?).map_err(model_err)?;
                times.model_s += started.secs();
                outputs(&out, &it.conditions)?
            }
            None => {
                let mut by_name: BTreeMap<String, Named> =
                    features.into_iter().map(|f| (f.0.clone(), f)).collect();
                it.conditions
                    .iter()
                    .map(|c| {
                        by_name
                            .remove(c)
                            .ok_or_else(|| SynthError::Model(format!("no encoder output {c:?}")))
                    })
                    .collect::<Result<_, _>>()?
            }
        };
        Ok(conds)
    }

    /// One row of unconditional conditions for windows shaped like `features`: zeros, or
    /// the pack's tensors broadcast to each feature's shape (batch 1) and conditioned.
    fn uncond_row(
        &mut self,
        pack: &Pack,
        ws: usize,
        features: &[Named],
        conds: &[Named],
        times: &mut StageTimes,
    ) -> Result<Vec<Named>, SynthError> {
        if let Some(row) = self.uncond.get(&ws) {
            return Ok(row.clone());
        }
        let m = &pack.manifest;
        let row: Vec<Named> = match &iterative(m)?.uncond {
            Uncond::Features { features: map } => {
                let mut empty = Vec::new();
                for (name, shape, _) in features {
                    let tensor = &map[name];
                    let (values, from) = pack
                        .tensor(tensor)
                        .zip(m.tensors.get(tensor).map(|t| t.shape.as_slice()))
                        .ok_or_else(|| {
                            SynthError::Model(format!("pack tensor {tensor:?} missing"))
                        })?;
                    let mut one = shape.clone();
                    one[0] = 1;
                    empty.push((name.clone(), one.clone(), broadcast(values, from, &one)?));
                }
                self.condition(m, empty, times)?
            }
            Uncond::Named(_) => conds
                .iter()
                .map(|(n, shape, data)| {
                    let mut one = shape.clone();
                    let rows = one[0].max(1) as usize;
                    one[0] = 1;
                    (n.clone(), one, vec![0.0; data.len() / rows])
                })
                .collect(),
        };
        self.uncond.insert(ws, row.clone());
        Ok(row)
    }
}

fn iterative(m: &PackManifest) -> Result<&crate::transform::pack::IterativeSpec, SynthError> {
    m.iterative
        .as_ref()
        .ok_or_else(|| SynthError::Model("iterative section missing".into()))
}

/// `values` (a tensor of shape `from`) broadcast to `shape` by numpy's rule: dims aligned
/// from the right, each equal or 1 in the tensor. Anything else is refused, so a transposed,
/// flattened or short tensor is never cycled into a feature it does not fit.
fn broadcast(values: &[f32], from: &[usize], shape: &[i64]) -> Result<Vec<f32>, SynthError> {
    let to: Vec<usize> = shape.iter().map(|&d| d.max(0) as usize).collect();
    let fits = from.len() <= to.len()
        && from
            .iter()
            .rev()
            .zip(to.iter().rev())
            .all(|(&f, &t)| f == t || f == 1);
    if !fits || from.iter().product::<usize>() != values.len() {
        return Err(SynthError::Model(format!(
            "an unconditional tensor of shape {from:?} ({} values) does not broadcast to {shape:?} (numpy's rule: trailing dims equal or 1)",
            values.len()
        )));
    }
    // The tensor's dims padded with leading 1s; a stride of 0 where a dim is broadcast.
    let mut dims = vec![1usize; to.len() - from.len()];
    dims.extend_from_slice(from);
    let mut strides = vec![0usize; to.len()];
    let mut step = 1;
    for k in (0..to.len()).rev() {
        strides[k] = if dims[k] == 1 { 0 } else { step };
        step *= dims[k];
    }
    let total: usize = to.iter().product();
    let mut out = Vec::with_capacity(total);
    let mut index = vec![0usize; to.len()];
    for _ in 0..total {
        out.push(
            values[index
                .iter()
                .zip(&strides)
                .map(|(i, s)| i * s)
                .sum::<usize>()],
        );
        for k in (0..to.len()).rev() {
            index[k] += 1;
            if index[k] < to[k] {
                break;
            }
            index[k] = 0;
        }
    }
    Ok(out)
}

/// The ODE loop of an iterative (flow-matching) pack: encode the video (and text) once,
/// integrate the velocity field with Euler steps from the noise (with classifier-free
/// guidance when `cfg_scale != 1`), then decode; returns each window's audio.
pub(super) fn run_iterative(
    pack: &Pack,
    graphs: &mut Iterative,
    (inputs, gathered): (Inputs<'_>, Vec<Named>),
    (noise, ws): (&[f32], usize),
    b: usize,
    times: &mut StageTimes,
) -> std::result::Result<Vec<Vec<f32>>, SynthError> {
    let m = &pack.manifest;
    let it = iterative(m)?;
    let noise_len = m.noise_len_for(ws);
    let mut features = graphs.encode(m, inputs, times)?;
    features.extend(gathered);
    let shapes: Vec<Named> = features
        .iter()
        .map(|(n, s, _)| (n.clone(), s.clone(), Vec::new()))
        .collect();
    let conds = graphs.condition(m, features, times)?;
    let guided = it.cfg_scale != 1.0;
    // Conditional rows first, then the unconditional ones: built once, fed every step.
    let mut fed = conds.clone();
    if guided {
        let row = graphs.uncond_row(pack, ws, &shapes, &conds, times)?;
        for ((_, shape, data), (_, _, u)) in fed.iter_mut().zip(&row) {
            for _ in 0..b {
                data.extend_from_slice(u);
            }
            shape[0] *= 2;
        }
    }
    let latent_shape = |rows: usize| {
        let mut shape = vec![rows as i64];
        shape.extend(it.latent_dims(noise_len));
        shape
    };
    // The conditions (both CFG rows) are bound to the velocity session once and stay bound
    // for every step; only the latent and the time are bound again per step.
    let mut binding = graphs.velocity.create_binding().map_err(model_err)?;
    for (name, shape, data) in &fed {
        let t = Tensor::from_array((shape.clone(), data.clone())).map_err(model_err)?;
        binding.bind_input(name.as_str(), &t).map_err(model_err)?;
    }
    let host = ort::memory::MemoryInfo::new(
        ort::memory::AllocationDevice::CPU,
        0,
        ort::memory::AllocatorType::Device,
        ort::memory::MemoryType::Default,
    )
    .map_err(model_err)?;
    let output = it.model_output();
    binding
        .bind_output_to_device(output, &host)
        .map_err(model_err)?;
    let rows = if guided { 2 * b } else { b };
    // One guided model evaluation at `x` and graph time `t`: `s * cond + (1 - s) * uncond`,
    // the rule of MMAudio's velocity and of Diff-Foley's noise (`u + s (c - u)`) alike.
    let mut eval = |x: &[f32], t: f32| -> std::result::Result<Vec<f32>, SynthError> {
        let mut xin = x.to_vec();
        if guided {
            xin.extend_from_slice(x);
        }
        let latent = Tensor::from_array((latent_shape(rows), xin)).map_err(model_err)?;
        let time = Tensor::from_array((vec![rows as i64], vec![t; rows])).map_err(model_err)?;
        binding
            .bind_input(m.noise.input.as_str(), &latent)
            .map_err(model_err)?;
        binding.bind_input("t", &time).map_err(model_err)?;
        let started = CpuTimer::start();
        let out = graphs.velocity.run_binding(&binding).map_err(model_err)?;
        times.model_s += started.secs();
        let v = extract(&out, output, rows * noise_len)?;
        let s = it.cfg_scale;
        Ok((0..x.len())
            .map(|j| {
                if guided {
                    s * v[j] + (1.0 - s) * v[b * noise_len + j]
                } else {
                    v[j]
                }
            })
            .collect())
    };
    let x = match &it.diffusion {
        // Diffusion: DPM-Solver++ 2M over the pack's schedule, from pure noise.
        Some(d) => {
            let schedule =
                super::diffusion::Schedule::scaled_linear(d.beta_start, d.beta_end, d.train_steps);
            super::diffusion::dpm_solver_pp_2m(&schedule, noise.to_vec(), it.steps, &mut eval)?
        }
        // Flow matching: Euler steps of the velocity from t_start to t_end.
        None => {
            let mut x = noise.to_vec();
            let n = it.steps;
            let h = (it.t_end - it.t_start) / n as f32;
            for i in 0..n {
                let v = eval(&x, it.t_start + i as f32 * h)?;
                for (xj, vj) in x.iter_mut().zip(v) {
                    *xj += h * vj;
                }
            }
            x
        }
    };
    let xt = Tensor::from_array((latent_shape(b), x)).map_err(model_err)?;
    let started = CpuTimer::start();
    let out = graphs
        .decoder
        .run(vec![(
            Cow::from(m.noise.input.clone()),
            SessionInputValue::from(xt),
        )])
        .map_err(model_err)?;
    times.model_s += started.secs();
    extract_windows(&out, "audio", b, ws)
}

#[cfg(test)]
mod tests {
    use super::broadcast;

    #[test]
    fn unconditional_tensors_broadcast_by_numpys_rule_only() {
        // A row over every position, and a whole feature as it is.
        let row = broadcast(&[1.0, 2.0], &[1, 2], &[1, 3, 2]).unwrap();
        assert_eq!(row, [1.0, 2.0, 1.0, 2.0, 1.0, 2.0]);
        let whole = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(broadcast(&whole, &[3, 2], &[1, 3, 2]).unwrap(), whole);
        // A column broadcast along the last dim.
        assert_eq!(
            broadcast(&[1.0, 2.0], &[2, 1], &[1, 2, 3]).unwrap(),
            [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
        );
        // 7 rows for 77, transposed, flattened: refused, never cycled.
        let v = vec![0.0; 28];
        assert!(broadcast(&v, &[7, 4], &[1, 77, 4]).is_err());
        let v = vec![0.0; 308];
        assert!(broadcast(&v, &[4, 77], &[1, 77, 4]).is_err());
        assert!(broadcast(&v, &[308], &[1, 77, 4]).is_err());
        // A shape that disagrees with the values is refused too.
        assert!(broadcast(&[1.0; 3], &[1, 2], &[1, 3, 2]).is_err());
    }
}
