//! The ODE loop of an iterative (flow-matching) pack: encode once, Euler steps with guidance, decode.

use super::*;
use crate::measure::CpuTimer;
use ort::session::Session;
use ort::value::Tensor;

/// The ODE loop of an iterative (flow-matching) pack: encode the video once, integrate the
/// velocity field with Euler steps from the noise (with classifier-free guidance when
/// `cfg_scale != 1`), then decode; returns each window's audio.
pub(super) fn run_iterative(
    m: &crate::transform::pack::PackManifest,
    (encoder, velocity, decoder): (&mut Session, &mut Session, &mut Session),
    video: Vec<(std::borrow::Cow<str>, ort::session::SessionInputValue)>,
    (noise, ws): (&[f32], usize),
    b: usize,
    times: &mut StageTimes,
) -> std::result::Result<Vec<Vec<f32>>, SynthError> {
    let model_err = |e: ort::Error| SynthError::Model(e.to_string());
    let noise_len = m.noise_len_for(ws);
    let Some(it) = &m.iterative else {
        return Err(SynthError::Model("iterative section missing".into()));
    };
    let started = CpuTimer::start();
    let enc = encoder.run(video).map_err(model_err)?;
    times.model_s += started.secs();
    let mut conds: Vec<(String, Vec<i64>, Vec<f32>)> = Vec::new();
    for name in &it.conditions {
        let (shape, data) = enc[name.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(model_err)?;
        conds.push((name.clone(), shape.iter().copied().collect(), data.to_vec()));
    }
    drop(enc);
    let mut x = noise.to_vec();
    let n = it.steps;
    let h = (it.t_end - it.t_start) / n as f32;
    let guided = it.cfg_scale != 1.0;
    let rows = if guided { 2 * b } else { b };
    for i in 0..n {
        let t = it.t_start + i as f32 * h;
        let mut xin = x.clone();
        if guided {
            xin.extend_from_slice(&x);
        }
        let mut inputs: Vec<(std::borrow::Cow<str>, ort::session::SessionInputValue)> = Vec::new();
        inputs.push((
            m.noise.input.clone().into(),
            Tensor::from_array((vec![rows as i64, noise_len as i64], xin))
                .map_err(model_err)?
                .into(),
        ));
        inputs.push((
            "t".into(),
            Tensor::from_array((vec![rows as i64], vec![t; rows]))
                .map_err(model_err)?
                .into(),
        ));
        for (name, shape, data) in &conds {
            let mut shape = shape.clone();
            let mut d = data.clone();
            if guided {
                // Conditional rows first, then the unconditional (zero) conditions.
                d.extend(std::iter::repeat_n(0.0, data.len()));
                shape[0] *= 2;
            }
            inputs.push((
                name.clone().into(),
                Tensor::from_array((shape, d)).map_err(model_err)?.into(),
            ));
        }
        let started = CpuTimer::start();
        let out = velocity.run(inputs).map_err(model_err)?;
        times.model_s += started.secs();
        let v = extract(&out, "v", rows * noise_len)?;
        let s = it.cfg_scale;
        for (j, xj) in x.iter_mut().enumerate() {
            let vj = if guided {
                s * v[j] + (1.0 - s) * v[b * noise_len + j]
            } else {
                v[j]
            };
            *xj += h * vj;
        }
    }
    let xt = Tensor::from_array((vec![b as i64, noise_len as i64], x)).map_err(model_err)?;
    let started = CpuTimer::start();
    let out = decoder
        .run(vec![(
            std::borrow::Cow::from(m.noise.input.clone()),
            ort::session::SessionInputValue::from(xt),
        )])
        .map_err(model_err)?;
    times.model_s += started.secs();
    extract_windows(&out, "audio", b, ws)
}
