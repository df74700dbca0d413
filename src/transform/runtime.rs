//! ONNX Runtime through `ort` (load-dynamic): finding the library, the one process-wide environment, and sessions.
//!
//! `ort` panics at its first call when the shared library is missing, unless it is initialised
//! from an explicit path; so the path is resolved and checked here first, and every failure
//! is an error that says what to do. The library comes from the PyPI `onnxruntime` wheel
//! (scripts/setup.sh unpacks it into `target/onnxruntime/`), which has no unversioned
//! `libonnxruntime.so` name, so the default dlopen lookup would never find it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use crate::error::{Error, Result};
use crate::transform::pack::{check_graph_io, ActualTensor, GraphSpec};
// The provider is part of what a pack describes (its batch sizes); re-exported here, where
// sessions are opened on it.
pub use crate::transform::pack::Provider;

/// Environment variable naming the ONNX Runtime shared library.
pub const DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// Environment variable that, set to 1 before the library loads, turns off ONNX Runtime's
/// telemetry completely (no device id, no event store under `~/.cache`). The binary sets it;
/// a program embedding this crate should set it before starting threads.
pub const TELEMETRY_ENV: &str = "ORT_DISABLE_TELEMETRY";

/// What the runtime is, for build reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RuntimeInfo {
    pub library: PathBuf,
    pub library_sha256: String,
    pub ort_crate: &'static str,
    pub provider: Provider,
}

static LIBRARY: OnceLock<std::result::Result<(PathBuf, String), String>> = OnceLock::new();

/// The ONNX Runtime library this process uses, and its sha256 (read once per process).
pub fn library() -> std::result::Result<&'static (PathBuf, String), String> {
    LIBRARY
        .get_or_init(|| {
            use sha2::Digest as _;
            let lib = find_library()?;
            // Streamed: the library is ~30 MB, which read whole would be a spike in peak RSS.
            let hash = |path: &Path| -> std::io::Result<String> {
                use std::io::Read as _;
                let (mut f, mut h) = (std::fs::File::open(path)?, sha2::Sha256::new());
                let mut buf = vec![0u8; 1 << 16];
                loop {
                    match f.read(&mut buf)? {
                        0 => return Ok(hex::encode(h.finalize())),
                        n => h.update(&buf[..n]),
                    }
                }
            };
            let sha = hash(&lib).map_err(|e| format!("{}: {e}", lib.display()))?;
            Ok((lib, sha))
        })
        .as_ref()
        .map_err(Clone::clone)
}

static ENV: OnceLock<std::result::Result<(ort::environment::Environment, RuntimeInfo), String>> =
    OnceLock::new();

/// Candidate locations, in order: `$ORT_DYLIB_PATH`, then `onnxruntime/` in the executable's
/// folder or up to three folders above it (so `target/onnxruntime/` is found from
/// `target/release/openx-sound` and from test binaries in `target/debug/deps/`).
pub fn find_library() -> std::result::Result<PathBuf, String> {
    if let Some(p) = std::env::var_os(DYLIB_ENV) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        return Err(format!(
            "{DYLIB_ENV} is set to {}, but there is no file there",
            p.display()
        ));
    }
    let mut searched = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        let mut dir = exe.parent().map(Path::to_path_buf);
        for _ in 0..4 {
            let Some(d) = dir else { break };
            let candidate_dir = d.join("onnxruntime");
            if let Some(lib) = versioned_lib(&candidate_dir) {
                return Ok(lib);
            }
            searched.push(candidate_dir.display().to_string());
            dir = d.parent().map(Path::to_path_buf);
        }
    }
    Err(format!(
        "ONNX Runtime (libonnxruntime.so) was not found. Run `bash scripts/setup.sh`, which unpacks it from the \
         onnxruntime 1.31.1 wheel into target/onnxruntime/, or set {DYLIB_ENV} to the library file. Searched: {}",
        searched.join(", ")
    ))
}

fn versioned_lib(dir: &Path) -> Option<PathBuf> {
    let mut libs: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libonnxruntime.so"))
        })
        .collect();
    libs.sort();
    libs.pop()
}

/// Initialises ONNX Runtime once per process (ort allows one environment) and returns it.
pub fn environment(
    provider: Provider,
) -> Result<&'static (ort::environment::Environment, RuntimeInfo)> {
    let env = ENV.get_or_init(|| {
        let (lib, sha) = library()?.clone();
        // Also suppresses runtime events where TELEMETRY_ENV was not set.
        let builder = ort::init_from(&lib)
            .map_err(|e| format!("cannot load ONNX Runtime from {}: {e}", lib.display()))?
            .with_telemetry(false);
        let builder = match provider {
            Provider::Cpu => builder,
            #[cfg(feature = "cuda")]
            Provider::Cuda => builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()]),
            #[cfg(not(feature = "cuda"))]
            Provider::Cuda => return Err(
                "this openx-sound was built without CUDA support; rebuild with `--features cuda`"
                    .to_string(),
            ),
        };
        let env = builder
            .build()
            .map_err(|e| format!("cannot start ONNX Runtime from {}: {e}", lib.display()))?;
        Ok((
            env,
            RuntimeInfo {
                library: lib,
                library_sha256: sha,
                ort_crate: "2.0.0-rc.15",
                provider,
            },
        ))
    });
    match env {
        Ok(e) if e.1.provider == provider => Ok(e),
        Ok(e) => Err(Error::Invalid(format!(
            "ONNX Runtime is already running with provider {:?} in this process",
            e.1.provider
        ))),
        Err(m) => Err(Error::Invalid(m.clone())),
    }
}

fn dtype_name(t: TensorElementType) -> String {
    format!("{t:?}").to_lowercase()
}

fn actual(outlets: &[ort::value::Outlet]) -> Vec<ActualTensor> {
    outlets
        .iter()
        .map(|o| match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => ActualTensor {
                name: o.name().to_string(),
                dtype: dtype_name(*ty),
                dims: shape.iter().copied().collect(),
            },
            other => ActualTensor {
                name: o.name().to_string(),
                dtype: format!("{other:?}"),
                dims: vec![],
            },
        })
        .collect()
}

/// Opens one graph of a pack (from its checked bytes; `path` is for messages) and checks its IO against pack.json. Sessions use one intra-op
/// thread: parallelism is across episodes, and single-threaded kernels keep results
/// independent of how many threads a machine has.
pub fn open_session(
    (provider, device): (Provider, Option<u32>),
    bytes: Option<&[u8]>,
    path: &Path,
    graph: &str,
    spec: &GraphSpec,
) -> Result<Session> {
    open_session_threads((provider, device), 1, bytes, path, graph, spec)
}

/// [`open_session`] with `threads` threads inside each operator: a session one process
/// shares across its workers (a pack whose weights are too large to hold once per worker)
/// uses every core in each run instead of one run per core.
pub fn open_session_threads(
    (provider, device): (Provider, Option<u32>),
    threads: usize,
    bytes: Option<&[u8]>,
    path: &Path,
    graph: &str,
    spec: &GraphSpec,
) -> Result<Session> {
    let (env, _) = environment(provider)?;
    let fail = |e: String| Error::schema(format!("graph {graph:?}: {e}"), path);
    let mut builder = Session::builder(env).map_err(|e| fail(e.to_string()))?;
    builder = builder
        .with_intra_threads(threads.max(1))
        .map_err(|e| fail(e.to_string()))?;
    builder = builder
        .with_inter_threads(1)
        .map_err(|e| fail(e.to_string()))?;
    builder = builder
        .with_deterministic_compute(true)
        .map_err(|e| fail(e.to_string()))?;
    // Memory patterns allocate one block per run for the intermediate tensors, beside the
    // arena. Without them peak RSS of a 200-episode build is 129 MB instead of 144 (203
    // instead of 234 with --jobs 2), at the same speed and with the same bytes.
    builder = builder
        .with_memory_pattern(false)
        .map_err(|e| fail(e.to_string()))?;
    // Weights allocated as they are, not from the arena, whose blocks grow by doubling.
    builder = builder
        .with_config_entry("session.use_device_allocator_for_initializers", "1")
        .map_err(|e| fail(e.to_string()))?;
    // One session per device: a worker given a device puts its session there (the
    // environment's provider covers the default device, CUDA_VISIBLE_DEVICES' first).
    #[cfg(feature = "cuda")]
    if let (Provider::Cuda, Some(d)) = (provider, device) {
        let ep = ort::ep::CUDA::default()
            .with_device_id(d as i32)
            .build()
            .error_on_failure();
        builder = builder
            .with_execution_providers([ep])
            .map_err(|e| fail(format!("CUDA device {d}: {e}")))?;
    }
    #[cfg(not(feature = "cuda"))]
    let _ = device;

    // A graph with external data is opened from its path so ONNX Runtime finds the weights
    // beside it, and so is one too large to hold (the pack has checked the files' sha256).
    let session = match bytes {
        Some(b) if spec.external_data.is_none() => builder.commit_from_memory(b),
        _ => builder.commit_from_file(path),
    }
    .map_err(|e| fail(e.to_string()))?;
    check_graph_io(
        graph,
        spec,
        &actual(session.inputs()),
        &actual(session.outputs()),
    )
    .map_err(|m| Error::schema(m, path))?;
    Ok(session)
}
