//! An episode's columns as Arrow arrays, typed by the schema.

use super::*;
use crate::model::{Column, Values};
use arrow_array::builder::{BinaryBuilder, BooleanBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int64Array, ListArray, StructArray,
    UInt64Array,
};
use arrow_buffer::{OffsetBuffer, ScalarBuffer};
use arrow_schema::{DataType, Field};
use std::sync::Arc;

/// Converts one column (all its steps) to an Arrow array matching `field`.
pub(super) fn column_array(
    col: Option<&Column>,
    field: &Field,
    rows: usize,
    identity: &str,
) -> Result<ArrayRef, SinkError> {
    let bad = |m: String| SinkError::Episode {
        identity: identity.to_string(),
        message: m,
    };
    let Some(col) = col else {
        return Ok(arrow_array::new_null_array(field.data_type(), rows));
    };
    if col.steps() != rows {
        return Err(bad(format!(
            "feature {:?} has {} rows, expected {rows}",
            col.leaf.key,
            col.steps()
        )));
    }
    Ok(match (field.data_type(), &col.values) {
        (DataType::Struct(fields), Values::Bytes(b)) => {
            let bytes = Arc::new(arrow_array::BinaryArray::from_iter_values(b.iter())) as ArrayRef;
            let path = arrow_array::new_null_array(&DataType::Utf8, rows);
            Arc::new(StructArray::try_new(
                fields.clone(),
                vec![bytes, path],
                None,
            )?)
        }
        (DataType::Binary, Values::Bytes(b)) => {
            let mut builder = BinaryBuilder::new();
            b.iter().for_each(|v| builder.append_value(v));
            Arc::new(builder.finish())
        }
        (DataType::Utf8, Values::Bytes(b)) => {
            let mut builder = StringBuilder::new();
            for v in b {
                let s = std::str::from_utf8(v).map_err(|_| {
                    bad(format!(
                        "feature {:?} holds bytes that are not UTF-8",
                        col.leaf.key
                    ))
                })?;
                builder.append_value(s);
            }
            Arc::new(builder.finish())
        }
        (DataType::FixedSizeList(item, n), values) => {
            let inner = flat_array(item.data_type(), values).map_err(bad)?;
            Arc::new(FixedSizeListArray::try_new(item.clone(), *n, inner, None)?)
        }
        (DataType::List(item), values) => {
            let inner = flat_array(item.data_type(), values).map_err(bad)?;
            let offsets: Vec<i32> = col.offsets.iter().map(|&o| o as i32).collect();
            Arc::new(ListArray::try_new(
                item.clone(),
                OffsetBuffer::new(ScalarBuffer::from(offsets)),
                inner,
                None,
            )?)
        }
        (dt, values) => flat_array(dt, values).map_err(bad)?,
    })
}

pub(super) fn flat_array(dt: &DataType, values: &Values) -> std::result::Result<ArrayRef, String> {
    Ok(match (dt, values) {
        (DataType::Boolean, Values::I64(v)) => {
            let mut b = BooleanBuilder::with_capacity(v.len());
            v.iter().for_each(|&x| b.append_value(x != 0));
            Arc::new(b.finish())
        }
        (DataType::Int64, Values::I64(v)) => Arc::new(Int64Array::from(v.clone())),
        (DataType::UInt64, Values::U64(v)) => Arc::new(UInt64Array::from(v.clone())),
        (DataType::Float32, Values::F32(v)) => Arc::new(Float32Array::from(v.clone())),
        (DataType::Float64, Values::F64(v)) => Arc::new(Float64Array::from(v.clone())),
        (dt, v) => return Err(format!("cannot store {} values as {dt}", v.storage())),
    })
}
