//! Model packs: a versioned `pack.json` plus its ONNX graphs, checksummed and checked against the graphs.
//!
//! The manifest declares everything the pipeline needs to feed and read a model: per video
//! input the fps, window length, frame size, resize rule, value range, mean/std and layout;
//! the noise input; the output sample rate, window and known delay; batch support; and, for
//! iterative (flow-matching) packs, the ODE settings. On load every file's sha256 is
//! verified and, once the runtime is up, every graph's input/output names, dtypes and
//! static dims are compared with the manifest, so a mismatch fails before any episode runs.

mod checks;
mod external;
mod files;
mod graph_io;
mod manifest;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

pub use checks::check_video_ranges;
pub use files::{Files, MAX_MANIFEST_BYTES};
pub use graph_io::{check_graph_io, ActualTensor};
pub use manifest::*;

/// A loaded, checksummed pack with its graphs in memory (they are small next to the data).
#[derive(Debug, Clone)]
pub struct Pack {
    /// Where it was loaded from (`<embedded>/...` for the built-in reference pack).
    pub dir: PathBuf,
    pub manifest: PackManifest,
    /// sha256 of pack.json, which pins every graph by its own sha256.
    pub sha256: String,
    /// Each graph's checked bytes, shared by every clone (each worker's synthesizer holds
    /// one); `None` for a graph too large to hold (see `HELD_GRAPH_BYTES`).
    graphs: BTreeMap<String, Option<std::sync::Arc<[u8]>>>,
    /// Version 2: the shipped float32 tensors, checked, by name.
    tensors: BTreeMap<String, Vec<f32>>,
    /// Version 2: the checked tokenizer JSON.
    tokenizer: Option<Vec<u8>>,
    /// Bytes of every graph and weight file: what one copy of the model holds in memory.
    pub weight_bytes: u64,
}

/// The reference pack, compiled into the binary so the tool runs without the repository.
/// The id of the embedded reference pack: a hand-built graph whose audio stands in for a V2A
/// model's (reports and summaries say so).
pub const REFERENCE_ID: &str = "oxs-reference";

const EMBEDDED_MANIFEST: &[u8] = include_bytes!("../../../pipelines/reference/pack.json");
const EMBEDDED_GRAPH: &[u8] = include_bytes!("../../../pipelines/reference/reference.onnx");

impl Pack {
    /// The embedded reference pack (`pipelines/reference`).
    pub fn embedded() -> Result<Pack> {
        let dir = PathBuf::from("<embedded>/pipelines/reference");
        let get = |file: &str| (file == "reference.onnx").then_some(EMBEDDED_GRAPH);
        Pack::from_parts(dir, EMBEDDED_MANIFEST, &Files::Embedded(&get))
    }

    /// Reads pack.json, checks its structure and every file's sha256 (each confined to the
    /// folder, a regular file of a size its kind allows), and that every weight file a graph
    /// names is one pack.json pins.
    pub fn load(dir: &Path) -> Result<Pack> {
        let path = dir.join("pack.json");
        if !dir.exists() {
            return Err(Error::Invalid(format!(
                "model pack folder {} does not exist (an MMAudio pack is made by pipelines/mmaudio/export.py: see pipelines/mmaudio/README.md)",
                dir.display()
            )));
        }
        if !path.exists() && dir.join("sync-model.json").exists() {
            return Err(Error::Invalid(format!(
                "{} holds a sync model (sync-model.json), not a model pack: give it as --sync-model {}, and a pack (a folder with pack.json) as --pack",
                dir.display(),
                dir.display()
            )));
        }
        let bytes = crate::paths::read_bounded(&path, files::MAX_MANIFEST_BYTES)
            .map_err(|e| Error::io(e, "cannot read model pack manifest", &path))?;
        let files = Files::Dir {
            dir,
            manifest: "pack.json",
        };
        Pack::from_parts(dir.to_path_buf(), &bytes, &files)
    }

    fn from_parts(dir: PathBuf, bytes: &[u8], files: &Files) -> Result<Pack> {
        let path = dir.join("pack.json");
        let manifest: PackManifest =
            serde_json::from_slice(bytes).map_err(|e| Error::json(&e, &path))?;
        let bad = |m: String| Error::schema(m, &path);
        if manifest.format != PACK_FORMAT
            || !(1..=PACK_FORMAT_VERSION).contains(&manifest.format_version)
        {
            return Err(bad(format!(
                "not an openx-sound pack of format version 1 to {PACK_FORMAT_VERSION} (format {:?} version {})",
                manifest.format, manifest.format_version
            )));
        }
        manifest.check().map_err(bad)?;
        let mut graphs = BTreeMap::new();
        let mut weight_bytes = 0u64;
        for (name, g) in &manifest.graphs {
            let (held, bytes) = files.graph(name, g)?;
            weight_bytes += bytes;
            graphs.insert(name.clone(), held);
        }
        let mut tensors = BTreeMap::new();
        for (name, t) in &manifest.tensors {
            let field = format!("tensor {name:?}");
            let want = t
                .shape
                .iter()
                .try_fold(4u64, |a, &d| a.checked_mul(d as u64))
                .ok_or_else(|| bad(format!("{field}: shape {:?} is too large", t.shape)))?;
            let data = files.read(&field, &t.file, want, &t.sha256)?;
            if data.len() as u64 != want {
                return Err(Error::schema(
                    format!(
                        "{field}: {} bytes, its shape {:?} needs {want}",
                        data.len(),
                        t.shape,
                    ),
                    dir.join(&t.file),
                ));
            }
            let values = data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            tensors.insert(name.clone(), values);
        }
        let tokenizer = match &manifest.text {
            Some(t) => Some(files.read(
                "tokenizer",
                &t.tokenizer,
                files::MAX_TOKENIZER_BYTES,
                &t.sha256,
            )?),
            None => None,
        };
        Ok(Pack {
            dir,
            manifest,
            sha256: hex::encode(Sha256::digest(bytes)),
            graphs,
            tensors,
            tokenizer,
            weight_bytes,
        })
    }

    /// A shipped tensor's values (row-major, the shape pack.json gives).
    pub fn tensor(&self, name: &str) -> Option<&[f32]> {
        self.tensors.get(name).map(Vec::as_slice)
    }

    /// The tokenizer JSON of a text-conditioned pack.
    pub fn tokenizer_json(&self) -> Option<&[u8]> {
        self.tokenizer.as_deref()
    }

    /// The checked bytes of one graph; `None` for one opened from its file (too large to
    /// hold) or not in the pack ([`Pack::has_graph`] tells them apart).
    pub fn graph(&self, name: &str) -> Option<&[u8]> {
        self.graphs.get(name).and_then(|g| g.as_deref())
    }

    pub fn has_graph(&self, name: &str) -> bool {
        self.graphs.contains_key(name)
    }

    /// Short label for reports: `id@version (sha256 prefix)`.
    pub fn label(&self) -> String {
        format!(
            "{}@{} ({})",
            self.manifest.id,
            self.manifest.version,
            &self.sha256[..12]
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Rate;

    fn repo() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
    }

    #[test]
    fn shipped_packs_load_and_check() {
        let p = Pack::load(&repo().join("pipelines/reference")).unwrap();
        assert_eq!(p.manifest.kind, PackKind::Oneshot);
        assert_eq!(p.manifest.video[0].fps, Rate::hz(25));
        let it = Pack::load(&repo().join("tests/data/packs/iterative-linear")).unwrap();
        assert_eq!(it.manifest.iterative.as_ref().unwrap().steps, 10);
    }

    #[test]
    fn embedded_pack_is_the_shipped_one() {
        let e = Pack::embedded().unwrap();
        assert_eq!(e.manifest.id, REFERENCE_ID);
        let d = Pack::load(&repo().join("pipelines/reference")).unwrap();
        assert_eq!(e.sha256, d.sha256);
        assert_eq!(e.graph("model"), d.graph("model"));
    }

    #[test]
    fn batch_size_follows_the_provider_and_is_checked() {
        let mut m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        assert_eq!(
            (m.batch.size(Provider::Cpu), m.batch.size(Provider::Cuda)),
            (1, 2)
        );
        m.batch.cpu = None;
        assert_eq!(m.batch.size(Provider::Cpu), 2);
        m.batch.cpu = Some(3);
        assert!(m.check().unwrap_err().contains("batch.cpu is 3"));
        m.batch.cpu = Some(0);
        assert!(m.check().is_err());
    }

    #[test]
    fn a_unit_encoder_must_be_an_encoder_reading_one_video_input_in_units() {
        let base = Pack::load(&repo().join("tests/data/packs/mmaudio-twin"))
            .unwrap()
            .manifest;
        base.check().unwrap();
        type Edit = Box<dyn Fn(&mut PackManifest)>;
        fn units(m: &mut PackManifest) -> &mut BTreeMap<String, UnitSpec> {
            &mut m.iterative.as_mut().unwrap().units
        }
        let cases: Vec<(&str, Edit)> = vec![
            (
                "\"velocity\" is not one of iterative.encoders",
                Box::new(|m| {
                    let u = units(m)["clip_image"].clone();
                    units(m).insert("velocity".into(), u);
                }),
            ),
            (
                "its input \"text_tokens\" is no video input",
                Box::new(|m| {
                    let u = units(m)["clip_image"].clone();
                    units(m).insert("clip_text".into(), u);
                }),
            ),
            (
                "a unit of this input is [N, 2, 3, 8, 8]",
                Box::new(|m| units(m).get_mut("clip_image").unwrap().frames = 2),
            ),
            (
                "11 units of 8 rows make [B, 88, D], but the conditioner reads \"sync_f\" as",
                Box::new(|m| {
                    let c = m.graphs.get_mut("conditions").unwrap();
                    c.inputs.get_mut("sync_f").unwrap().shape[1] = Dim::Fixed(96);
                }),
            ),
            (
                "chunk 0 1 to 4096",
                Box::new(|m| units(m).get_mut("sync_video").unwrap().chunk = 0),
            ),
            (
                "frames 101 and stride 8 must be 1 to the window's 100",
                Box::new(|m| units(m).get_mut("sync_video").unwrap().frames = 101),
            ),
        ];
        for (want, edit) in cases {
            let mut m = base.clone();
            edit(&mut m);
            let e = m.check().unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn every_size_is_range_checked_and_named() {
        let base = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        type Edit = Box<dyn Fn(&mut PackManifest)>;
        let cases: Vec<(&str, Edit)> = vec![
            (
                "audio.sample_rate is 0",
                Box::new(|m| m.audio.sample_rate = 0),
            ),
            (
                "audio.window_samples is 0",
                Box::new(|m| m.audio.window_samples = 0),
            ),
            (
                "audio.window_samples is 99999999999",
                Box::new(|m| m.audio.window_samples = 99_999_999_999),
            ),
            (
                "audio.output_delay_samples is 192000",
                Box::new(|m| m.audio.output_delay_samples = 192_000),
            ),
            (
                "video[0].size[1] is 100000",
                Box::new(|m| m.video[0].size[1] = 100_000),
            ),
            ("batch.max is 5000", Box::new(|m| m.batch.max = 5000)),
            (
                "values per run",
                Box::new(|m| {
                    m.video[0].size = [4096, 4096];
                    m.batch.max = 64;
                }),
            ),
        ];
        for (want, edit) in cases {
            let mut m = base.clone();
            edit(&mut m);
            let e = m.check().unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
        let mut m = base.clone();
        m.iterative = Some(IterativeSpec {
            latent_shape: vec![0],
            solver: "euler".into(),
            steps: 4,
            t_start: 0.0,
            t_end: 1.0,
            cfg_scale: 1.0,
            uncond: Uncond::Named("zeros".into()),
            conditions: vec![],
            encoders: vec![],
            conditioner: None,
            diffusion: None,
            units: Default::default(),
        });
        assert!(m.check().unwrap_err().contains("zero dimension"));
        if let Some(it) = m.iterative.as_mut() {
            it.latent_shape = vec![usize::MAX, 4];
        }
        assert!(m.check().unwrap_err().contains("over"));
    }

    #[test]
    fn window_arithmetic_is_checked() {
        let mut m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        m.video[0].window_frames = 199;
        assert!(m.check().unwrap_err().contains("is not the audio window"));
    }

    #[test]
    fn window_granules_are_checked() {
        let m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        m.check().unwrap();
        let with = |f: &dyn Fn(&mut WindowSpec)| {
            let mut m = m.clone();
            f(m.window.as_mut().unwrap());
            m.check().unwrap_err()
        };
        assert!(with(&|w| w.max_frames = 100).contains("window_frames 200"));
        assert!(with(&|w| w.min_frames = 7).contains("multiples of granule_frames"));
        assert!(with(&|w| w.granule_samples = 4000).contains("not 5 whole frames"));
        assert!(with(&|w| w.granule_frames = 0).contains("at least 1"));
        assert!(with(&|w| w.context_frames = usize::MAX).contains("fewer than max_frames"));
    }

    #[test]
    fn io_mismatch_names_the_tensor() {
        let m = Pack::load(&repo().join("pipelines/reference"))
            .unwrap()
            .manifest;
        let spec = &m.graphs["model"];
        let ok_in = vec![
            ActualTensor {
                name: "frames".into(),
                dtype: "float32".into(),
                dims: vec![-1, -1, 3, 64, 64],
            },
            ActualTensor {
                name: "noise".into(),
                dtype: "float32".into(),
                dims: vec![-1, -1],
            },
            ActualTensor {
                name: "frames_per_step".into(),
                dtype: "float32".into(),
                dims: vec![-1, 1],
            },
        ];
        let out = vec![ActualTensor {
            name: "audio".into(),
            dtype: "float32".into(),
            dims: vec![-1, -1],
        }];
        check_graph_io("model", spec, &ok_in, &out).unwrap();
        let mut bad = ok_in.clone();
        bad[0].dims[3] = 100;
        let e = check_graph_io("model", spec, &bad, &out).unwrap_err();
        assert!(e.contains("\"frames\"") && e.contains("100"), "{e}");
        // A window length the pack declares variable must be variable in the graph.
        let mut bad = ok_in.clone();
        bad[0].dims[1] = 200;
        assert!(check_graph_io("model", spec, &bad, &out).is_err());
        // A fixed declaration over a dynamic graph dim is a promise to feed that size.
        let mut fixed = spec.clone();
        fixed.inputs.get_mut("frames").unwrap().shape[1] = Dim::Fixed(200);
        check_graph_io("model", &fixed, &ok_in, &out).unwrap();
        let mut bad = ok_in.clone();
        bad[1].name = "z".into();
        assert!(check_graph_io("model", spec, &bad, &out)
            .unwrap_err()
            .contains("\"noise\""));
    }
}
