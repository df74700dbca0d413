//! One batch's model inputs and outputs written as tensors, for parity checks against a model's own code.
//!
//! `openx-sound synth --model-inputs DIR` writes, for the first batch it runs, every input the
//! graphs are fed (each video input, the token ids, the noise) and the batch's audio, each as
//! a raw little-endian file (`<name>.f32` / `<name>.i64`, the pack's own tensor format), with
//! `tensors.json` giving each one's file, dtype and shape. A script running the model's
//! reference implementation on the same tensors then compares outputs (pipelines/mmaudio).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

#[derive(Serialize)]
struct Entry {
    file: String,
    dtype: &'static str,
    shape: Vec<i64>,
}

/// The tensors of one batch, collected before they are written.
#[derive(Default)]
pub(super) struct Batch {
    entries: BTreeMap<String, Entry>,
    bytes: Vec<(String, Vec<u8>)>,
}

impl Batch {
    pub(super) fn f32(&mut self, name: &str, shape: Vec<i64>, values: &[f32]) {
        let file = format!("{name}.f32");
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.push(name, file, "float32", shape, bytes);
    }

    pub(super) fn i64(&mut self, name: &str, shape: Vec<i64>, values: &[i64]) {
        let file = format!("{name}.i64");
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.push(name, file, "int64", shape, bytes);
    }

    fn push(
        &mut self,
        name: &str,
        file: String,
        dtype: &'static str,
        shape: Vec<i64>,
        bytes: Vec<u8>,
    ) {
        self.bytes.push((file.clone(), bytes));
        self.entries
            .insert(name.to_string(), Entry { file, dtype, shape });
    }

    /// Writes every tensor, then tensors.json (last, so a folder with it is complete).
    /// A tensor named so that its file would not be one plain name inside `dir` (a graph
    /// input called `../x`, say) is refused before anything is written.
    pub(super) fn write(self, dir: &Path, text: &[Option<String>]) -> std::io::Result<()> {
        for (file, _) in &self.bytes {
            if let Some(why) = crate::paths::plain_name(file) {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!("a graph input's tensor file {file:?} cannot be written inside the folder: {why}"),
                ));
            }
        }
        std::fs::create_dir_all(dir)?;
        for (file, bytes) in &self.bytes {
            crate::atomic::write(&dir.join(file), bytes)?;
        }
        let index = serde_json::json!({ "tensors": self.entries, "text": text });
        let mut json = serde_json::to_vec_pretty(&index).map_err(std::io::Error::other)?;
        json.push(b'\n');
        crate::atomic::write(&dir.join("tensors.json"), &json)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tensor_named_out_of_its_folder_is_refused_before_anything_is_written() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("inputs");
        for name in ["../../x", "/abs/x", ".hidden", ""] {
            let mut b = Batch::default();
            b.f32("frames", vec![1], &[0.0]);
            b.f32(name, vec![1], &[1.0]);
            let e = b.write(&dir, &[]).unwrap_err().to_string();
            assert!(
                e.contains("cannot be written inside the folder"),
                "{name}: {e}"
            );
            assert!(!dir.exists(), "{name}: something was written");
        }
        assert!(!tmp.path().parent().unwrap().join("x").exists());
        let mut b = Batch::default();
        b.f32("frames", vec![1], &[0.0]);
        b.write(&dir, &[]).unwrap();
        assert!(dir.join("frames.f32").is_file());
    }
}
