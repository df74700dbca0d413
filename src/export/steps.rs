//! The source columns of a read-back steps table, by kind: camera views, numeric tensors, text.

use arrow_array::cast::AsArray;
use arrow_array::{Array, RecordBatch};
use arrow_schema::DataType;

/// Columns every steps table has before the source's own (schemas/README.md).
pub(crate) const FIXED: [&str; 6] = [
    "episode_index",
    "frame_index",
    "index",
    "timestamp",
    "audio_start",
    "audio_end",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `struct<bytes, path>`: the encoded JPEG/PNG bytes of an 8-bit RGB view.
    Image,
    /// `struct<bytes, path>` of a uint16 view: depth as 16-bit grayscale PNG.
    Depth16,
    /// A float32 view (depth), its PNG bytes as the source holds them: the float bits
    /// bitcast into 8-bit RGBA.
    DepthF32,
    /// Numbers (scalars, fixed or variable lists) of any numeric or bool type.
    Numeric,
    Text,
    /// Anything else: kept where a format can hold bytes.
    Binary,
}

#[derive(Debug, Clone)]
pub(crate) struct Column {
    /// The steps table's column name (`observation.image`).
    pub name: String,
    /// The source feature key (`steps/observation/image`), from the field metadata.
    pub source_key: String,
    pub index: usize,
    pub kind: Kind,
}

/// The source columns of `batch`, in table order.
pub(crate) fn columns(batch: &RecordBatch) -> Vec<Column> {
    batch
        .schema()
        .fields()
        .iter()
        .enumerate()
        .filter(|(_, f)| !FIXED.contains(&f.name().as_str()))
        .map(|(index, f)| {
            let dtype = f.metadata().get("source_dtype").map(String::as_str);
            let kind = match (f.data_type(), dtype) {
                (DataType::Struct(_), Some("uint16")) => Kind::Depth16,
                (DataType::Struct(_), _) => Kind::Image,
                (DataType::Utf8 | DataType::LargeUtf8, _) => Kind::Text,
                (DataType::Binary | DataType::LargeBinary, Some("float32")) => Kind::DepthF32,
                (DataType::Binary | DataType::LargeBinary, _) => Kind::Binary,
                _ => Kind::Numeric,
            };
            Column {
                name: f.name().clone(),
                source_key: f
                    .metadata()
                    .get("source_key")
                    .cloned()
                    .unwrap_or_else(|| format!("steps/{}", f.name().replace('.', "/"))),
                index,
                kind,
            }
        })
        .collect()
}

/// The encoded frame of an image column at step `t`.
pub(crate) fn image(batch: &RecordBatch, c: &Column, t: usize) -> Option<Vec<u8>> {
    let s = batch.column(c.index).as_struct_opt()?;
    let b = s.column_by_name("bytes")?.as_binary_opt::<i32>()?;
    (t < b.len() && b.is_valid(t)).then(|| b.value(t).to_vec())
}

/// The bytes of a plain binary column at step `t` (a float32 view's PNG).
pub(crate) fn binary(batch: &RecordBatch, c: &Column, t: usize) -> Option<Vec<u8>> {
    let b = batch.column(c.index).as_binary_opt::<i32>()?;
    (t < b.len() && b.is_valid(t)).then(|| b.value(t).to_vec())
}

/// The encoded frame of a view at step `t`, whatever its kind (image struct or binary).
pub(crate) fn frame(batch: &RecordBatch, c: &Column, t: usize) -> Option<Vec<u8>> {
    match c.kind {
        Kind::DepthF32 => binary(batch, c, t),
        _ => image(batch, c, t),
    }
}

/// The depth views of a steps table, which 8-bit video cannot carry.
pub(crate) fn is_depth(c: &Column) -> bool {
    matches!(c.kind, Kind::Depth16 | Kind::DepthF32)
}

/// The text of a text column at step `t`.
pub(crate) fn text(batch: &RecordBatch, c: &Column, t: usize) -> Option<String> {
    let s = batch.column(c.index).as_string_opt::<i32>()?;
    (t < s.len() && s.is_valid(t)).then(|| s.value(t).to_string())
}

/// "jpeg" or "png" for Foxglove's and LeRobot's format fields, from the bytes.
pub(crate) fn image_format(bytes: &[u8]) -> &'static str {
    match crate::model::ImageFormat::sniff(bytes) {
        crate::model::ImageFormat::Png => "png",
        _ => "jpeg",
    }
}
