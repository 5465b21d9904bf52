//! The EBML layer: element headers (ID and size variable-length integers) and scalar payloads,
//! read at absolute byte offsets over any `Read + Seek`. Every size is checked against its
//! parent's end (and so against the file's length) before anything is allocated.

use crate::RecordError;
use std::io::{Read, Seek, SeekFrom};

/// Element IDs used by the reader (Matroska's, with their length markers).
pub mod id {
    pub const EBML: u32 = 0x1A45_DFA3;
    pub const DOC_TYPE: u32 = 0x4282;
    pub const SEGMENT: u32 = 0x1853_8067;
    pub const SEEK_HEAD: u32 = 0x114D_9B74;
    pub const SEEK: u32 = 0x4DBB;
    pub const SEEK_ID: u32 = 0x53AB;
    pub const SEEK_POSITION: u32 = 0x53AC;
    pub const INFO: u32 = 0x1549_A966;
    pub const TIMESTAMP_SCALE: u32 = 0x2A_D7B1;
    pub const TRACKS: u32 = 0x1654_AE6B;
    pub const TRACK_ENTRY: u32 = 0xAE;
    pub const TRACK_NUMBER: u32 = 0xD7;
    pub const TRACK_UID: u32 = 0x73C5;
    pub const TRACK_TYPE: u32 = 0x83;
    pub const CODEC_ID: u32 = 0x86;
    pub const CODEC_PRIVATE: u32 = 0x63A2;
    pub const NAME: u32 = 0x536E;
    pub const DEFAULT_DURATION: u32 = 0x23_E383;
    pub const VIDEO: u32 = 0xE0;
    pub const PIXEL_WIDTH: u32 = 0xB0;
    pub const PIXEL_HEIGHT: u32 = 0xBA;
    pub const ATTACHMENTS: u32 = 0x1941_A469;
    pub const ATTACHED_FILE: u32 = 0x61A7;
    pub const FILE_NAME: u32 = 0x466E;
    pub const FILE_DATA: u32 = 0x465C;
    pub const FILE_UID: u32 = 0x46AE;
    pub const TAGS: u32 = 0x1254_C367;
    pub const TAG: u32 = 0x7373;
    pub const TARGETS: u32 = 0x63C0;
    pub const TAG_TRACK_UID: u32 = 0x63C5;
    pub const TAG_ATTACHMENT_UID: u32 = 0x63C6;
    pub const SIMPLE_TAG: u32 = 0x67C8;
    pub const TAG_NAME: u32 = 0x45A3;
    pub const TAG_STRING: u32 = 0x4487;
    pub const CLUSTER: u32 = 0x1F43_B675;
    pub const TIMESTAMP: u32 = 0xE7;
    pub const SIMPLE_BLOCK: u32 = 0xA3;
    pub const BLOCK_GROUP: u32 = 0xA0;
    pub const BLOCK: u32 = 0xA1;
    pub const CUES: u32 = 0x1C53_BB6B;
    pub const CHAPTERS: u32 = 0x1043_A770;
}

/// A human name for an element ID, for error messages.
pub fn name(element: u32) -> &'static str {
    use id::*;
    match element {
        EBML => "EBML header",
        SEGMENT => "Segment",
        SEEK_HEAD => "SeekHead",
        INFO => "Info",
        TIMESTAMP_SCALE => "TimestampScale",
        TRACKS => "Tracks",
        TRACK_ENTRY => "TrackEntry",
        CODEC_PRIVATE => "CodecPrivate",
        ATTACHMENTS => "Attachments",
        ATTACHED_FILE => "AttachedFile",
        FILE_DATA => "FileData",
        TAGS => "Tags",
        TAG => "Tag",
        SIMPLE_TAG => "SimpleTag",
        CLUSTER => "Cluster",
        TIMESTAMP => "Cluster Timestamp",
        SIMPLE_BLOCK => "SimpleBlock",
        BLOCK_GROUP => "BlockGroup",
        BLOCK => "Block",
        CUES => "Cues",
        _ => "element",
    }
}

/// Whether `element` can only appear directly under the Segment: a Cluster of unknown size ends
/// where one of these starts.
pub fn is_top_level(element: u32) -> bool {
    use id::*;
    matches!(
        element,
        SEEK_HEAD | INFO | TRACKS | ATTACHMENTS | TAGS | CLUSTER | CUES | CHAPTERS
    )
}

/// One element's header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    /// The element ID (with its length marker, as Matroska writes them).
    pub id: u32,
    /// Byte offset of the element's first ID byte.
    pub offset: u64,
    /// Byte offset of its payload.
    pub data: u64,
    /// Byte offset just past its payload (for an unknown size: the parent's end).
    pub end: u64,
    /// Whether the size was the "unknown" marker.
    pub unknown_size: bool,
    /// Whether the element runs past the end of the file (`end` is then the file's end): a
    /// master's children before the cut are still readable; a payload is not.
    pub truncated: bool,
}

impl Header {
    /// Payload length in bytes.
    #[allow(clippy::len_without_is_empty)]
    pub fn len(&self) -> u64 {
        self.end - self.data
    }
}

/// Positioned reads over the underlying stream, remembering where it stands to avoid seeks.
pub struct Src<R> {
    inner: R,
    len: u64,
    at: u64,
}

impl<R: Read + Seek> Src<R> {
    /// Wrap `inner`, measuring its length.
    pub fn new(mut inner: R) -> Result<Self, RecordError> {
        let len = inner
            .seek(SeekFrom::End(0))
            .map_err(|source| RecordError::Io { offset: 0, source })?;
        inner
            .seek(SeekFrom::Start(0))
            .map_err(|source| RecordError::Io { offset: 0, source })?;
        Ok(Self { inner, len, at: 0 })
    }

    /// The stream's length in bytes.
    #[allow(clippy::len_without_is_empty)]
    pub fn len(&self) -> u64 {
        self.len
    }

    /// Fill `buf` from byte `offset`; reading past `limit` (or the end) is a truncation of
    /// `element`.
    pub fn read_at(
        &mut self,
        offset: u64,
        buf: &mut [u8],
        limit: u64,
        element: u32,
    ) -> Result<(), RecordError> {
        let end = offset.checked_add(buf.len() as u64);
        if end.is_none_or(|e| e > limit.min(self.len)) {
            return Err(RecordError::Truncated {
                offset,
                element: name(element),
            });
        }
        if self.at != offset {
            self.inner
                .seek(SeekFrom::Start(offset))
                .map_err(|source| RecordError::Io { offset, source })?;
            self.at = offset;
        }
        match self.inner.read_exact(buf) {
            Ok(()) => {
                self.at = offset + buf.len() as u64;
                Ok(())
            }
            Err(e) => {
                // Position unknown after a failed read: force a seek next time.
                self.at = u64::MAX;
                if e.kind() == std::io::ErrorKind::UnexpectedEof {
                    Err(RecordError::Truncated {
                        offset,
                        element: name(element),
                    })
                } else {
                    Err(RecordError::Io { offset, source: e })
                }
            }
        }
    }

    /// Read the element header at `offset`, whose parent ends at `parent_end`.
    pub fn header(&mut self, offset: u64, parent_end: u64) -> Result<Header, RecordError> {
        let parent_end = parent_end.min(self.len);
        let mut b = [0u8; 1];
        self.read_at(offset, &mut b, parent_end, 0)?;
        let id_len = b[0].leading_zeros() as usize + 1;
        if id_len > 4 {
            return Err(RecordError::corrupt(
                offset,
                "element",
                format!("invalid element ID byte {:#04x}", b[0]),
            ));
        }
        let mut idb = [0u8; 4];
        idb[0] = b[0];
        self.read_at(offset + 1, &mut idb[1..id_len], parent_end, 0)?;
        let id = idb[..id_len]
            .iter()
            .fold(0u32, |a, &x| (a << 8) | u32::from(x));
        let size_at = offset + id_len as u64;
        self.read_at(size_at, &mut b, parent_end, id)?;
        let size_len = b[0].leading_zeros() as usize + 1;
        if size_len > 8 {
            return Err(RecordError::corrupt(
                size_at,
                name(id),
                "invalid element size (first byte 0)".into(),
            ));
        }
        let mut sb = [0u8; 8];
        sb[0] = b[0];
        self.read_at(size_at + 1, &mut sb[1..size_len], parent_end, id)?;
        let marker_mask = if size_len == 8 { 0 } else { 0xFFu8 >> size_len };
        let mut size = u64::from(sb[0] & marker_mask);
        for &x in &sb[1..size_len] {
            size = (size << 8) | u64::from(x);
        }
        let all_ones = (1u64 << (7 * size_len)) - 1;
        let data = size_at + size_len as u64;
        let unknown_size = size == all_ones;
        let mut truncated = false;
        let end = if unknown_size {
            parent_end
        } else {
            match data.checked_add(size) {
                Some(e) if e <= parent_end => e,
                // Past a parent that itself reaches the file's end: the file was cut short.
                Some(_) if parent_end == self.len && data <= self.len => {
                    truncated = true;
                    self.len
                }
                _ => {
                    return Err(RecordError::corrupt(
                        offset,
                        name(id),
                        format!(
                            "size {size} runs past its parent's end at byte {parent_end} (file is {} bytes)",
                            self.len
                        ),
                    ));
                }
            }
        };
        Ok(Header {
            id,
            offset,
            data,
            end,
            unknown_size,
            truncated,
        })
    }

    /// The payload of `h` as bytes (bounded by its parent, so by the file's length).
    pub fn bytes(&mut self, h: &Header, out: &mut Vec<u8>) -> Result<(), RecordError> {
        check_whole(h)?;
        out.clear();
        out.resize(h.len() as usize, 0);
        self.read_at(h.data, out, h.end, h.id)
    }

    /// An unsigned integer payload (0 to 8 bytes).
    pub fn uint(&mut self, h: &Header) -> Result<u64, RecordError> {
        check_whole(h)?;
        if h.len() > 8 {
            return Err(RecordError::corrupt(
                h.offset,
                name(h.id),
                format!("integer of {} bytes", h.len()),
            ));
        }
        let mut b = [0u8; 8];
        let n = h.len() as usize;
        self.read_at(h.data, &mut b[..n], h.end, h.id)?;
        Ok(b[..n].iter().fold(0u64, |a, &x| (a << 8) | u64::from(x)))
    }

    /// A string payload (trailing NULs dropped, invalid UTF-8 replaced).
    pub fn string(&mut self, h: &Header) -> Result<String, RecordError> {
        let mut v = Vec::new();
        self.bytes(h, &mut v)?;
        while v.last() == Some(&0) {
            v.pop();
        }
        Ok(String::from_utf8_lossy(&v).into_owned())
    }
}

/// A payload cut by the end of the file is a truncation.
pub fn check_whole(h: &Header) -> Result<(), RecordError> {
    if h.truncated {
        return Err(RecordError::Truncated {
            offset: h.offset,
            element: name(h.id),
        });
    }
    Ok(())
}

/// A variable-length integer of a block header (track number, lace sizes) at `buf[*pos..]`,
/// advancing `pos`; `None` when malformed or cut short.
pub fn vint_in(buf: &[u8], pos: &mut usize) -> Option<u64> {
    let first = *buf.get(*pos)?;
    let len = first.leading_zeros() as usize + 1;
    if len > 8 {
        return None;
    }
    let bytes = buf.get(*pos..*pos + len)?;
    let mask = if len == 8 { 0 } else { 0xFFu8 >> len };
    let mut v = u64::from(first & mask);
    for &x in &bytes[1..] {
        v = (v << 8) | u64::from(x);
    }
    *pos += len;
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    #[test]
    fn header_reads_ids_sizes_and_unknown_sizes() {
        // Cluster, size 2 (1 byte), then a Void of unknown size.
        let bytes = [0x1F, 0x43, 0xB6, 0x75, 0x82, 0xE7, 0x80, 0xEC, 0xFF];
        let mut s = Src::new(Cursor::new(bytes.to_vec())).unwrap();
        let h = s.header(0, 9).unwrap();
        assert_eq!((h.id, h.data, h.end), (id::CLUSTER, 5, 7));
        let v = s.header(7, 9).unwrap();
        assert!(v.unknown_size);
        assert_eq!(v.end, 9);
    }

    #[test]
    fn sizes_past_the_parent_are_corruption() {
        // A Void of 8 bytes inside a parent of 4, in a file of 12.
        let bytes = [0xEC, 0x88, 0, 0, 0xEC, 0x8F, 0, 0, 0, 0, 0, 0];
        let mut s = Src::new(Cursor::new(bytes.to_vec())).unwrap();
        let e = s.header(0, 4).unwrap_err();
        assert_eq!(e.offset(), Some(0));
        // Past the file's end: a truncated element, its payload unreadable.
        let h = s.header(4, 12).unwrap();
        assert!(h.truncated);
        assert!(check_whole(&h).is_err());
    }

    #[test]
    fn block_vints() {
        let mut p = 0;
        assert_eq!(vint_in(&[0x81], &mut p), Some(1));
        let mut p = 0;
        assert_eq!(vint_in(&[0x40, 0x02], &mut p), Some(2));
        assert_eq!(p, 2);
        let mut p = 0;
        assert_eq!(vint_in(&[0x40], &mut p), None);
    }
}
