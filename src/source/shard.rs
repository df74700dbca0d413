//! A shard opened as a record stream where it lies: a local file, a cached copy or a ranged
//! remote object. The one room where TFRecord framing meets storage, so that neither the
//! framing (`tfrecord.rs`) nor the remote store (`remote/`, which checks fetched copies
//! record by record) imports the other's caller.

use std::io;
use std::path::Path;

use crate::source::remote::Input;
use crate::source::tfrecord::{RecordReader, FOOTER_LEN, HEADER_LEN};

impl RecordReader<Input> {
    /// Opens a shard (a local file or a remote object) for reading, with the default bound.
    pub fn open(path: &Path) -> io::Result<Self> {
        let (input, len) = Input::open(path)?;
        Ok(Self::new(input, len, path.to_path_buf()))
    }

    /// Opens a file positioned at a known record (from a plan), so one record is read
    /// without scanning the ones before it.
    pub fn open_at(path: &Path, offset: u64, index: u64) -> io::Result<Self> {
        Self::open_in(Input::open(path)?, path, offset, index)
    }

    /// [`RecordReader::open_at`] for a record whose data length is known: an object in a
    /// store is read in one ranged request for exactly its bytes.
    pub fn open_record(path: &Path, offset: u64, index: u64, len: u64) -> io::Result<Self> {
        let whole = HEADER_LEN + len.saturating_add(FOOTER_LEN);
        Self::open_in(Input::open_range(path, whole)?, path, offset, index)
    }

    fn open_in(input: (Input, u64), path: &Path, offset: u64, index: u64) -> io::Result<Self> {
        Self::positioned(input.0, input.1, path.to_path_buf(), offset, index)
    }
}
