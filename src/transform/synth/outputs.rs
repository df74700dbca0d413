//! What a model run gives back: its outputs read as exactly the values expected, and the
//! error an episode gets when a run or its audio fails.

use crate::transform::align::AudioError;

/// Why one episode got no audio. The build skips it and reports the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    #[error("camera view {0:?} is not an image feature of this episode")]
    NoCamera(String),
    #[error("the episode has no steps")]
    NoSteps,
    #[error("camera {key:?} step {step}: {message}")]
    Frame {
        key: String,
        step: usize,
        message: String,
    },
    #[error("model run failed: {0}")]
    Model(String),
    #[error("{0}")]
    Audio(#[from] AudioError),
}

/// An ONNX Runtime failure as the synthesizer reports it.
pub(super) fn model_err(e: ort::Error) -> SynthError {
    SynthError::Model(e.to_string())
}

/// Output `name` split into `b` windows of `ws` samples.
pub(super) fn extract_windows(
    out: &ort::session::SessionOutputs,
    name: &str,
    b: usize,
    ws: usize,
) -> std::result::Result<Vec<Vec<f32>>, SynthError> {
    let data = extract_slice(out, name, b * ws)?;
    Ok(data.chunks_exact(ws).map(<[f32]>::to_vec).collect())
}

pub(super) fn extract(
    out: &ort::session::SessionOutputs,
    name: &str,
    want: usize,
) -> std::result::Result<Vec<f32>, SynthError> {
    Ok(extract_slice(out, name, want)?.to_vec())
}

pub(super) fn extract_slice<'o>(
    out: &'o ort::session::SessionOutputs,
    name: &str,
    want: usize,
) -> std::result::Result<&'o [f32], SynthError> {
    let (_, data) = out[name]
        .try_extract_tensor::<f32>()
        .map_err(|e| SynthError::Model(e.to_string()))?;
    if data.len() != want {
        return Err(SynthError::Model(format!(
            "output {name:?} has {} values, expected {want}",
            data.len()
        )));
    }
    Ok(data)
}
