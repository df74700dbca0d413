//! The CUDA path's model run: inputs written into pinned host memory and bound to the
//! session, so ONNX Runtime copies each to the device once per batch by DMA, and the output
//! bound to host memory. Built with `--features cuda` only; not yet run on a GPU.

use ort::memory::{AllocationDevice, Allocator, AllocatorType, MemoryInfo, MemoryType};
use ort::session::Session;
use ort::value::Tensor;

use super::inputs::RawInput;
use super::outputs::{extract_slice, SynthError};

pub(super) fn run_pinned(
    model: &mut Session,
    inputs: &[RawInput],
    output: &str,
    want: usize,
) -> Result<Vec<f32>, SynthError> {
    let err = |e: ort::Error| SynthError::Model(format!("CUDA: {e}"));
    let pinned = MemoryInfo::new(
        AllocationDevice::CUDA_PINNED,
        0,
        AllocatorType::Device,
        MemoryType::CPUInput,
    )
    .map_err(err)?;
    // The session's pinned allocator is an arena: batches reuse its blocks instead of
    // paying cudaHostAlloc each time.
    let allocator = Allocator::new(model, pinned).map_err(err)?;
    let mut binding = model.create_binding().map_err(err)?;
    for (name, shape, data) in inputs {
        let dims: Vec<usize> = shape.iter().map(|&d| d as usize).collect();
        let mut t = Tensor::<f32>::new(&allocator, dims).map_err(err)?;
        t.extract_tensor_mut().1.copy_from_slice(data);
        binding.bind_input(*name, &t).map_err(err)?;
    }
    let host = MemoryInfo::new(
        AllocationDevice::CPU,
        0,
        AllocatorType::Device,
        MemoryType::Default,
    )
    .map_err(err)?;
    binding.bind_output_to_device(output, &host).map_err(err)?;
    let out = model.run_binding(&binding).map_err(err)?;
    Ok(extract_slice(&out, output, want)?.to_vec())
}
