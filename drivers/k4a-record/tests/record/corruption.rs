//! Damaged copies of the real recording: cut short at many offsets, bytes flipped at many
//! offsets. Each either reads or fails with a typed error carrying a byte offset; never a panic;
//! captures before the damage are delivered.

use holorig_k4a_record::{Decoder, RawCapture, RecordError, Recording};
use std::io::Cursor;

fn real() -> Vec<u8> {
    std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/k4a/pyk4a-recording.mkv"),
    )
    .unwrap()
}

/// Read everything; the number of captures decoded and the first error.
fn read_all(bytes: Vec<u8>) -> (usize, Option<RecordError>) {
    let mut rec = match Recording::open(Cursor::new(bytes)) {
        Ok(r) => r,
        Err(e) => return (0, Some(e)),
    };
    let _ = rec.calibration();
    let dec = Decoder::new(rec.info());
    let mut raw = RawCapture::default();
    let mut cap = holorig_core::capture::Capture::default();
    let mut n = 0;
    loop {
        match rec.next_raw(&mut raw, true) {
            Ok(true) => {
                if let Err(e) = dec.decode(&raw, &mut cap) {
                    return (n, Some(e));
                }
                n += 1;
            }
            Ok(false) => return (n, None),
            Err(e) => return (n, Some(e)),
        }
    }
}

fn assert_located(e: &RecordError, len: usize, what: &str) {
    match e {
        RecordError::Unsupported(_) | RecordError::NoCalibration | RecordError::Calibration(_) => {}
        _ => {
            let off = e
                .offset()
                .unwrap_or_else(|| panic!("{what}: no offset in {e}"));
            assert!(off <= len as u64, "{what}: offset {off} past the end: {e}");
            assert!(e.to_string().contains("byte"), "{what}: {e}");
        }
    }
}

#[test]
fn truncated_anywhere_is_a_located_error() {
    let full = real();
    let first_block_end = 224_667; // the colour SimpleBlock ends here, the depth block starts
    let mut offsets: Vec<usize> = (0..8000).step_by(7).collect();
    offsets.extend((8000..full.len()).step_by(9973));
    offsets.extend([first_block_end, full.len() - 1, full.len() - 17]);
    for cut in offsets {
        let (n, err) = read_all(full[..cut].to_vec());
        match err {
            Some(e) => assert_located(&e, cut, &format!("cut at {cut}")),
            None => assert!(n <= 1),
        }
    }
    // Cut inside the depth block: the colour frame before it still arrives, then the error.
    let mut rec = Recording::open(Cursor::new(full[..600_000].to_vec())).unwrap();
    let mut raw = RawCapture::default();
    assert!(rec.next_raw(&mut raw, true).unwrap());
    assert!(raw.color.present && !raw.depth.present);
    let e = rec.next_raw(&mut raw, true).unwrap_err();
    assert!(
        matches!(
            e,
            RecordError::Corrupt { .. } | RecordError::Truncated { .. }
        ),
        "{e}"
    );
    assert!(
        e.to_string().contains("Cluster") || e.to_string().contains("SimpleBlock"),
        "{e}"
    );
    assert!(!rec.next_raw(&mut raw, true).unwrap());
}

#[test]
fn flipped_bytes_read_or_fail_cleanly() {
    let full = real();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut offsets: Vec<usize> = (0..7600).step_by(5).collect();
    for _ in 0..150 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        offsets.push((state % full.len() as u64) as usize);
    }
    for (i, at) in offsets.into_iter().enumerate() {
        let mut b = full.clone();
        b[at] ^= [0xFF, 0x80, 0x01, 0x40][i % 4];
        if let (_, Some(e)) = read_all(b) {
            assert_located(&e, full.len(), &format!("flip at {at}"));
        }
    }
}

#[test]
fn not_a_recording() {
    let (_, e) = read_all(b"{\"CalibrationInformation\": {}}".to_vec());
    assert!(matches!(e, Some(RecordError::Unsupported(_))), "{e:?}");
    let (_, e) = read_all(Vec::new());
    assert!(
        matches!(e, Some(RecordError::Truncated { offset: 0, .. })),
        "{e:?}"
    );
}
