//! TFRecord framing: streaming reader and deterministic writer, CRC32C-checked, with bounded lengths.
//!
//! Layout of one record (little-endian), from TensorFlow's `record_writer.cc`:
//! `u64 length | u32 masked_crc32c(length) | data[length] | u32 masked_crc32c(data)`.
//!
//! We do not use the `tfrecord` crate: it allocates a buffer sized by the untrusted length
//! field (a corrupt or hostile header aborts the process) and its writer is not
//! byte-reproducible. This reader checks the length CRC, the configured bound and the bytes
//! left in the file *before* allocating, and holds exactly one record in memory.

use std::io::{self, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Size of the header (length + its CRC) in bytes.
pub const HEADER_LEN: u64 = 12;
/// Size of the footer (data CRC) in bytes.
pub const FOOTER_LEN: u64 = 4;
/// Default upper bound on one record. Real OXE episodes are tens of MB; 2 GiB leaves room
/// for the largest while still refusing absurd lengths before allocating them.
pub const DEFAULT_MAX_RECORD_LEN: u64 = 2 << 30;

const MASK_DELTA: u32 = 0xa282_ead8;

/// TensorFlow's masked CRC32C (`tsl/lib/hash/crc32c.h`).
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let c = crc32c::crc32c(data);
    c.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// What went wrong with one record. Every variant carries the byte offset of the record start.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecordError {
    #[error("length CRC mismatch at byte offset {offset} (stored {stored:#010x}, computed {computed:#010x})")]
    LengthCrc {
        offset: u64,
        stored: u32,
        computed: u32,
    },
    #[error("data CRC mismatch at byte offset {offset} (record of {len} bytes; stored {stored:#010x}, computed {computed:#010x})")]
    DataCrc {
        offset: u64,
        len: u64,
        stored: u32,
        computed: u32,
    },
    #[error("record at byte offset {offset} claims {len} bytes, above the limit of {max} bytes")]
    TooLong { offset: u64, len: u64, max: u64 },
    #[error("record at byte offset {offset} claims {len} bytes but only {left} bytes remain in the file (truncated?)")]
    PastEnd { offset: u64, len: u64, left: u64 },
    #[error("file ends {left} bytes into a record header at byte offset {offset} (truncated)")]
    TruncatedHeader { offset: u64, left: u64 },
}

impl RecordError {
    /// Byte offset in the file where the bad record starts.
    pub fn offset(&self) -> u64 {
        match *self {
            RecordError::LengthCrc { offset, .. }
            | RecordError::DataCrc { offset, .. }
            | RecordError::TooLong { offset, .. }
            | RecordError::PastEnd { offset, .. }
            | RecordError::TruncatedHeader { offset, .. } => offset,
        }
    }
}

/// One framed record, its position in the file, and the raw payload.
#[derive(Debug, Clone)]
pub struct Record {
    /// 0-based index of the record in the file, counting records that failed to frame.
    pub index: u64,
    /// Byte offset of the record header.
    pub offset: u64,
    pub data: Vec<u8>,
    /// The record's masked CRC32C of `data`, as stored and verified.
    pub crc: u32,
}

/// One item of a shard: a good record, or a bad one that was skipped.
#[derive(Debug)]
pub enum Item {
    Record(Record),
    /// The record at `index` could not be read. When `resync_to` is set, the reader scanned
    /// forward and found the next valid header there (the bytes in between are lost).
    Bad {
        index: u64,
        error: RecordError,
        resync_to: Option<u64>,
    },
}

/// Streaming reader over one TFRecord file.
pub struct RecordReader<R> {
    inner: R,
    path: PathBuf,
    pos: u64,
    file_len: u64,
    max_len: u64,
    next_index: u64,
    done: bool,
}

impl<R: Read + Seek> RecordReader<R> {
    pub fn new(inner: R, file_len: u64, path: PathBuf) -> Self {
        RecordReader {
            inner,
            path,
            pos: 0,
            file_len,
            max_len: DEFAULT_MAX_RECORD_LEN,
            next_index: 0,
            done: false,
        }
    }

    /// A reader whose next record is record `index` at byte `offset` (from a plan), so one
    /// record is read without scanning the ones before it.
    pub fn positioned(
        mut inner: R,
        file_len: u64,
        path: PathBuf,
        offset: u64,
        index: u64,
    ) -> io::Result<Self> {
        inner.seek(SeekFrom::Start(offset))?;
        let mut r = Self::new(inner, file_len, path);
        r.pos = offset;
        r.next_index = index;
        Ok(r)
    }

    /// Sets the largest record length accepted.
    pub fn with_max_len(mut self, max_len: u64) -> Self {
        self.max_len = max_len;
        self
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the next item. `Ok(None)` at a clean end of file; `Err` only for I/O errors of the
    /// file itself (which end the shard).
    pub fn next_item(&mut self) -> io::Result<Option<Item>> {
        if self.done || self.pos >= self.file_len {
            return Ok(None);
        }
        let offset = self.pos;
        let index = self.next_index;
        self.next_index += 1;
        let left = self.file_len - offset;
        if left < HEADER_LEN {
            self.done = true;
            return Ok(Some(Item::Bad {
                index,
                error: RecordError::TruncatedHeader { offset, left },
                resync_to: None,
            }));
        }
        let mut header = [0u8; HEADER_LEN as usize];
        self.inner.read_exact(&mut header)?;
        let (len, header_ok) = parse_header(&header);
        if let Err(error) = header_ok.map_err(|(stored, computed)| RecordError::LengthCrc {
            offset,
            stored,
            computed,
        }) {
            return self.resync_from(offset + 1, index, error).map(Some);
        }
        // From here the header verified, so the next record can start no earlier than just
        // past it. Every failure below scans from there, whatever the length said: a record
        // cut short or a length the file cannot hold must not cost the records after it.
        let past_header = offset + HEADER_LEN;
        if len > self.max_len {
            let error = RecordError::TooLong {
                offset,
                len,
                max: self.max_len,
            };
            return self.resync_from(past_header, index, error).map(Some);
        }
        let body_left = left - HEADER_LEN;
        if len.saturating_add(FOOTER_LEN) > body_left {
            let error = RecordError::PastEnd {
                offset,
                len,
                left: body_left,
            };
            return self.resync_from(past_header, index, error).map(Some);
        }
        // Safe to allocate: the length passed its CRC, the bound, and fits in the file. Read
        // into spare capacity: zeroing it first was 3% of planning.
        let mut data = Vec::with_capacity(len as usize);
        (&mut self.inner).take(len).read_to_end(&mut data)?;
        if data.len() as u64 != len {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        let mut footer = [0u8; FOOTER_LEN as usize];
        self.inner.read_exact(&mut footer)?;
        self.pos = offset + HEADER_LEN + len + FOOTER_LEN;
        let stored = u32::from_le_bytes(footer);
        let computed = masked_crc32c(&data);
        if stored != computed {
            // Either a flipped byte (the next record starts right after this one, and the
            // scan finds it there) or a record cut short (the next one starts inside the
            // claimed length): scanning from past the header recovers both.
            let error = RecordError::DataCrc {
                offset,
                len,
                stored,
                computed,
            };
            return self.resync_from(past_header, index, error).map(Some);
        }
        Ok(Some(Item::Record(Record {
            index,
            offset,
            data,
            crc: stored,
        })))
    }

    /// After a bad record the framing is lost: scan forward byte by byte from `start` for the
    /// next position holding a header whose length CRC verifies and whose length fits. A
    /// false match needs a 32-bit CRC collision, and the record it frames must then also pass
    /// its data CRC to be used; if it does not, the scan resumes just past *its* header, so
    /// a false match never hides an intact record either.
    fn resync_from(&mut self, start: u64, index: u64, error: RecordError) -> io::Result<Item> {
        let mut candidate = start;
        self.inner.seek(SeekFrom::Start(candidate))?;
        let mut window: Vec<u8> = Vec::with_capacity(HEADER_LEN as usize);
        let mut buf = [0u8; 64 * 1024];
        loop {
            // Keep a sliding window of the 12 bytes starting at `candidate`.
            while window.len() < HEADER_LEN as usize {
                let n = self.inner.read(&mut buf[..1])?;
                if n == 0 {
                    self.done = true;
                    self.pos = self.file_len;
                    return Ok(Item::Bad {
                        index,
                        error,
                        resync_to: None,
                    });
                }
                window.push(buf[0]);
            }
            let mut header = [0u8; HEADER_LEN as usize];
            header.copy_from_slice(&window);
            let (len, ok) = parse_header(&header);
            let left = self.file_len - candidate;
            if ok.is_ok() && len <= self.max_len && len + HEADER_LEN + FOOTER_LEN <= left {
                self.inner.seek(SeekFrom::Start(candidate))?;
                self.pos = candidate;
                return Ok(Item::Bad {
                    index,
                    error,
                    resync_to: Some(candidate),
                });
            }
            window.remove(0);
            candidate += 1;
        }
    }
}

fn parse_header(header: &[u8; 12]) -> (u64, Result<(), (u32, u32)>) {
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&header[..8]);
    let mut crc_bytes = [0u8; 4];
    crc_bytes.copy_from_slice(&header[8..]);
    let len = u64::from_le_bytes(len_bytes);
    let stored = u32::from_le_bytes(crc_bytes);
    let computed = masked_crc32c(&len_bytes);
    (
        len,
        if stored == computed {
            Ok(())
        } else {
            Err((stored, computed))
        },
    )
}

/// Writes one framed record.
pub fn write_record<W: Write>(w: &mut W, data: &[u8]) -> io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    w.write_all(&len)?;
    w.write_all(&masked_crc32c(&len).to_le_bytes())?;
    w.write_all(data)?;
    w.write_all(&masked_crc32c(data).to_le_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn file_of(records: &[&[u8]]) -> Vec<u8> {
        let mut out = Vec::new();
        for r in records {
            write_record(&mut out, r).unwrap();
        }
        out
    }

    fn read_all(bytes: Vec<u8>, max: u64) -> Vec<Item> {
        let len = bytes.len() as u64;
        let mut r = RecordReader::new(Cursor::new(bytes), len, "mem".into()).with_max_len(max);
        let mut items = Vec::new();
        while let Some(item) = r.next_item().unwrap() {
            items.push(item);
        }
        items
    }

    fn payloads(items: &[Item]) -> Vec<Vec<u8>> {
        items
            .iter()
            .filter_map(|i| match i {
                Item::Record(r) => Some(r.data.clone()),
                Item::Bad { .. } => None,
            })
            .collect()
    }

    #[test]
    fn crc32c_check_value() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn round_trip() {
        let items = read_all(file_of(&[b"one", b"", b"three"]), 1 << 20);
        assert_eq!(
            payloads(&items),
            vec![b"one".to_vec(), vec![], b"three".to_vec()]
        );
    }

    #[test]
    fn flipped_data_byte_skips_one_record() {
        let mut bytes = file_of(&[b"aaaa", b"bbbb", b"cccc"]);
        // Second record's data starts at 20 (first is 12+4+4) + 12.
        bytes[20 + 12 + 1] ^= 0x40;
        let items = read_all(bytes, 1 << 20);
        assert_eq!(payloads(&items), vec![b"aaaa".to_vec(), b"cccc".to_vec()]);
        assert!(matches!(
            items[1],
            Item::Bad {
                index: 1,
                error: RecordError::DataCrc { offset: 20, .. },
                resync_to: Some(40),
                ..
            }
        ));
    }

    #[test]
    fn flipped_length_byte_resyncs_to_next_record() {
        let mut bytes = file_of(&[b"aaaa", b"bbbb", b"cccc"]);
        bytes[20] ^= 0x01;
        let items = read_all(bytes, 1 << 20);
        assert_eq!(payloads(&items), vec![b"aaaa".to_vec(), b"cccc".to_vec()]);
        match &items[1] {
            Item::Bad {
                error: RecordError::LengthCrc { offset: 20, .. },
                resync_to: Some(40),
                ..
            } => {}
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn huge_length_with_valid_crc_is_refused_before_allocating() {
        // A header claiming 1 TiB with a correct CRC: must not allocate, must not abort.
        let len = (1u64 << 40).to_le_bytes();
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&len);
        bytes.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        bytes.extend_from_slice(&[0u8; 32]);
        let items = read_all(bytes.clone(), DEFAULT_MAX_RECORD_LEN);
        assert!(matches!(
            items[0],
            Item::Bad {
                error: RecordError::TooLong { .. },
                ..
            }
        ));
        // Under a larger bound it is still refused, because the file is too short.
        let items = read_all(bytes, u64::MAX);
        assert!(matches!(
            items[0],
            Item::Bad {
                error: RecordError::PastEnd { .. },
                ..
            }
        ));
    }

    #[test]
    fn record_cut_short_keeps_the_next_intact_record() {
        let intact = file_of(&[b"aaaaaaaa", b"bbbbbbbbbbbbbbbb", b"cccc", b"dddd"]);
        // Cut 6 bytes out of the second record's data (it starts at 24 + 12): its header
        // still claims 16 bytes, so trusting it would swallow the start of "cccc" (now at 50).
        let mut bytes = intact[..24 + 12 + 5].to_vec();
        bytes.extend_from_slice(&intact[24 + 12 + 11..]);
        let items = read_all(bytes, 1 << 20);
        assert_eq!(
            payloads(&items),
            vec![b"aaaaaaaa".to_vec(), b"cccc".to_vec(), b"dddd".to_vec()]
        );
        assert!(matches!(
            items[1],
            Item::Bad {
                error: RecordError::DataCrc { offset: 24, .. },
                resync_to: Some(50),
                ..
            }
        ));
    }

    #[test]
    fn lengths_at_and_past_the_bound_recover_the_same_way() {
        // A valid-CRC header claiming exactly the bound, and one byte more, each followed by
        // two intact records: both must be skipped alone.
        for claimed in [DEFAULT_MAX_RECORD_LEN, DEFAULT_MAX_RECORD_LEN + 1] {
            let len = claimed.to_le_bytes();
            let mut bytes = Vec::new();
            bytes.extend_from_slice(&len);
            bytes.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
            bytes.extend_from_slice(&file_of(&[b"next", b"last"]));
            let items = read_all(bytes, DEFAULT_MAX_RECORD_LEN);
            assert_eq!(
                payloads(&items),
                vec![b"next".to_vec(), b"last".to_vec()],
                "claimed {claimed}"
            );
            assert!(matches!(
                items[0],
                Item::Bad {
                    resync_to: Some(12),
                    ..
                }
            ));
        }
    }

    #[test]
    fn truncated_file_reports_offset() {
        let mut bytes = file_of(&[b"aaaa", b"bbbbbbbb"]);
        bytes.truncate(bytes.len() - 3);
        let items = read_all(bytes, 1 << 20);
        assert_eq!(payloads(&items), vec![b"aaaa".to_vec()]);
        assert!(matches!(
            items[1],
            Item::Bad {
                error: RecordError::PastEnd { offset: 20, .. },
                ..
            }
        ));
        let items = read_all(file_of(&[b"aaaa", b"bbbb"])[..25].to_vec(), 1 << 20);
        assert!(matches!(
            items[1],
            Item::Bad {
                error: RecordError::TruncatedHeader {
                    offset: 20,
                    left: 5
                },
                ..
            }
        ));
    }
}
