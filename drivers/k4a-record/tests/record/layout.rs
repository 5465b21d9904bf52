//! Layouts other muxers produce: Tags and Attachments moved after the clusters (found through
//! the SeekHead, as mkvmerge and ffmpeg place them), the same file cut before them (frames
//! still play), and a laced image block (refused with its byte offset).

use holorig_k4a_calibration::DepthMode;
use holorig_k4a_record::{
    Frames, Image, RawCapture, RecordError, Recording, RecordingHeader, RecordingWriter,
};
use std::io::Cursor;

const SERIAL: &str = "000777888999";
const CAPTURES: u64 = 3;

fn calibration_json() -> Vec<u8> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/k4a/pyk4a-calibration.json");
    std::fs::read(p).expect("the shared calibration JSON")
}

/// A depth-only recording (NFOV 2x2 binned, 320x288) of `CAPTURES` frames whose pixels encode
/// their capture index, in our writer's layout (header elements before the clusters).
fn recording() -> Vec<u8> {
    let header = RecordingHeader {
        serial: SERIAL.into(),
        depth_mode: Some(DepthMode::NfovBinned),
        color: None,
        ir: false,
        calibration_json: Some(calibration_json()),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(Cursor::new(Vec::new()), &header).unwrap();
    let mut depth = vec![0u16; 320 * 288];
    for k in 0..CAPTURES {
        for (i, d) in depth.iter_mut().enumerate() {
            *d = (500 + 100 * k as usize + i % 97) as u16;
        }
        w.write_frames(&Frames {
            depth: Some(Image {
                data: &depth,
                device_timestamp_us: 1_000 + 33_333 * k,
            }),
            ..Default::default()
        })
        .unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn vint(b: &[u8], p: &mut usize) -> u64 {
    let first = b[*p];
    let len = first.leading_zeros() as usize + 1;
    let mut v = u64::from(first) & ((1u64 << (8 - len)) - 1);
    for k in 1..len {
        v = (v << 8) | u64::from(b[*p + k]);
    }
    *p += len;
    v
}

fn id(b: &[u8], p: &mut usize) -> u32 {
    let len = b[*p].leading_zeros() as usize + 1;
    let v = b[*p..*p + len]
        .iter()
        .fold(0u32, |a, &x| (a << 8) | u32::from(x));
    *p += len;
    v
}

fn put_id(out: &mut Vec<u8>, el: u32) {
    let bytes = el.to_be_bytes();
    let skip = bytes.iter().take_while(|&&x| x == 0).count();
    out.extend_from_slice(&bytes[skip..]);
}

/// An 8-byte size, so element lengths do not depend on the values written.
fn put_size8(out: &mut Vec<u8>, n: u64) {
    out.push(0x01);
    out.extend_from_slice(&n.to_be_bytes()[1..]);
}

const SEGMENT: u32 = 0x1853_8067;
const SEEK_HEAD: u32 = 0x114D_9B74;
const TAGS: u32 = 0x1254_C367;
const ATTACHMENTS: u32 = 0x1941_A469;
const CLUSTER: u32 = 0x1F43_B675;

/// A top-level element: its ID and its whole bytes (header included).
type Element = (u32, Vec<u8>);

/// The file's EBML header bytes, the Segment's top-level elements and the byte offset of the
/// Segment's data.
fn split(file: &[u8]) -> (Vec<u8>, Vec<Element>, usize) {
    let mut p = 0;
    id(file, &mut p);
    let n = vint(file, &mut p) as usize;
    let ebml = file[..p + n].to_vec();
    p += n;
    assert_eq!(id(file, &mut p), SEGMENT);
    let first = file[p];
    let unknown = first.leading_zeros() as usize + 1 == 8 && file[p + 1..p + 8] == [0xFF; 7];
    let n = vint(file, &mut p) as usize;
    let end = if unknown { file.len() } else { p + n };
    let data_start = p;
    let mut children = Vec::new();
    while p < end {
        let start = p;
        let el = id(file, &mut p);
        let n = vint(file, &mut p) as usize;
        p += n;
        children.push((el, file[start..p].to_vec()));
    }
    (ebml, children, data_start)
}

/// The same recording with Tags and Attachments moved after the Cues, and a SeekHead listing
/// every other top-level element at its new place; `keep` limits the file to that many
/// bytes of the Segment's data (a file cut short).
fn remuxed(keep: Option<usize>) -> (Vec<u8>, usize) {
    let (ebml, children, _) = split(&recording());
    let (trailing, mut body): (Vec<_>, Vec<_>) = children
        .into_iter()
        .filter(|(el, _)| *el != SEEK_HEAD)
        .partition(|(el, _)| *el == TAGS || *el == ATTACHMENTS);
    assert_eq!(
        trailing.len(),
        2,
        "our writer puts Tags and Attachments in the header"
    );
    body.extend(trailing);
    let seek_head = |positions: &[(u32, u64)]| {
        let mut entries = Vec::new();
        for &(el, at) in positions {
            let mut seek = Vec::new();
            let mut idb = Vec::new();
            put_id(&mut idb, el);
            seek.push(0x53);
            seek.push(0xAB);
            seek.push(0x80 | idb.len() as u8);
            seek.extend_from_slice(&idb);
            seek.extend_from_slice(&[0x53, 0xAC, 0x88]);
            seek.extend_from_slice(&at.to_be_bytes());
            put_id(&mut entries, 0x4DBB);
            put_size8(&mut entries, seek.len() as u64);
            entries.extend_from_slice(&seek);
        }
        let mut out = Vec::new();
        put_id(&mut out, SEEK_HEAD);
        put_size8(&mut out, entries.len() as u64);
        out.extend_from_slice(&entries);
        out
    };
    let listed: Vec<u32> = body
        .iter()
        .map(|(el, _)| *el)
        .filter(|el| *el != CLUSTER)
        .collect();
    let head_len = seek_head(&listed.iter().map(|&el| (el, 0)).collect::<Vec<_>>()).len();
    let mut positions = Vec::new();
    let mut at = head_len as u64;
    let mut first_trailing = 0;
    for (el, bytes) in &body {
        if *el != CLUSTER {
            positions.push((*el, at));
        }
        if (*el == TAGS || *el == ATTACHMENTS) && first_trailing == 0 {
            first_trailing = at as usize;
        }
        at += bytes.len() as u64;
    }
    let mut data = seek_head(&positions);
    for (_, bytes) in &body {
        data.extend_from_slice(bytes);
    }
    let data_len = data.len();
    data.truncate(keep.unwrap_or(data_len));
    let mut file = ebml;
    put_id(&mut file, SEGMENT);
    put_size8(&mut file, data_len as u64);
    file.extend_from_slice(&data);
    (file, first_trailing)
}

fn captures(rec: &mut Recording<Cursor<Vec<u8>>>) -> Vec<(u64, u16)> {
    let mut raw = RawCapture::default();
    let mut out = Vec::new();
    while rec.next_raw(&mut raw, true).unwrap() {
        let d = &raw.depth.data;
        out.push((
            raw.device_timestamp_us().unwrap(),
            u16::from_be_bytes([d[0], d[1]]),
        ));
    }
    out
}

#[test]
fn tags_and_attachments_after_the_clusters_are_found_through_the_seek_head() {
    let (file, _) = remuxed(None);
    let mut rec = Recording::open(Cursor::new(file)).unwrap();
    assert_eq!(rec.info().serial, SERIAL);
    assert!(rec.info().calibration_json().is_some());
    rec.calibration()
        .expect("the attachment after the clusters");
    assert_eq!(
        captures(&mut rec),
        vec![(1_000, 500), (34_333, 600), (67_666, 700)]
    );
}

#[test]
fn a_file_cut_before_its_trailing_tags_still_plays() {
    let (_, first_trailing) = remuxed(None);
    let (file, _) = remuxed(Some(first_trailing + 11));
    let mut rec = Recording::open(Cursor::new(file)).unwrap();
    // The tags are gone (the serial with them) and so is the calibration; the frames are not.
    assert_eq!(rec.info().serial, "");
    assert!(matches!(rec.calibration(), Err(RecordError::NoCalibration)));
    assert_eq!(captures(&mut rec).len(), CAPTURES as usize);
}

#[test]
fn a_laced_image_block_is_refused_at_its_offset() {
    let mut file = recording();
    let (_, children, mut at) = split(&file);
    // The first cluster's first SimpleBlock: cluster header, then its Timestamp child.
    for (el, bytes) in &children {
        if *el == CLUSTER {
            break;
        }
        at += bytes.len();
    }
    let mut p = at;
    assert_eq!(id(&file, &mut p), CLUSTER);
    vint(&file, &mut p);
    let block = loop {
        let start = p;
        let el = id(&file, &mut p);
        let n = vint(&file, &mut p) as usize;
        if el == 0xA3 {
            break (start, p);
        }
        p += n;
    };
    let (block_offset, data) = block;
    // Track number (1-byte vint), 2-byte relative time, then the flags.
    file[data + 3] |= 0b0000_0110;
    let mut rec = Recording::open(Cursor::new(file)).unwrap();
    let mut raw = RawCapture::default();
    let e = rec.next_raw(&mut raw, true).unwrap_err();
    assert_eq!(e.offset(), Some(block_offset as u64), "{e}");
    assert!(e.to_string().contains("laced DEPTH block"), "{e}");
}
