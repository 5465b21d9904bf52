//! Replays every input under tests/fuzz-regressions/slm_stream/ (minimised finds of the fuzz
//! crate's `slm_stream` target, fuzz/README.md) through that target's path: open the raw stream,
//! read every frame. Must not panic, and must not allocate what a damaged header claims.

use holorig_core::slm::SlmFrame;
use holorig_slm::raw::{RawError, RawReader};
use std::path::{Path, PathBuf};

fn inputs() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions/slm_stream");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .expect("the regression folder")
        .map(|e| e.unwrap().path())
        .collect();
    v.sort();
    v
}

/// Every frame of the stream at `path`, then how it ended.
fn read_all(path: &Path) -> (u64, Result<(), RawError>) {
    let mut reader = match RawReader::open(path) {
        Ok(r) => r,
        Err(e) => return (0, Err(e)),
    };
    let mut frame = SlmFrame::default();
    let mut frames = 0;
    loop {
        match reader.read_into(&mut frame) {
            Ok(true) => {
                assert_eq!(frame.planes.len(), reader.wavelengths_nm.len());
                let n = frame.width as usize * frame.height as usize;
                assert!(frame.planes.iter().all(|p| p.len() == n));
                frames += 1;
            }
            Ok(false) => return (frames, Ok(())),
            Err(e) => return (frames, Err(e)),
        }
    }
}

#[test]
fn every_kept_input_reads_or_errors() {
    let inputs = inputs();
    assert!(!inputs.is_empty());
    for path in inputs {
        let (_, end) = read_all(&path);
        if let Err(e) = end {
            // Typed, and naming the file.
            assert!(e.to_string().contains(&path.display().to_string()), "{e}");
        }
    }
}

fn kept(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz-regressions/slm_stream")
        .join(name)
}

#[test]
fn a_frame_larger_than_u32_pixels_is_cut_short_not_an_overflow() {
    // 4294311941 x 2 pixels, 3 planes, the record's head and then nothing: width * height
    // overflowed u32 (a panic with overflow checks).
    let (frames, end) = read_all(&kept("width-times-height-overflows-u32.raw"));
    assert_eq!(frames, 0);
    match end {
        Err(RawError::Truncated { frame, offset, .. }) => assert_eq!((frame, offset), (0, 36)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_huge_claimed_frame_allocates_only_what_arrives() {
    // 65535 x 65535, 16 planes: 68 GB a frame that the old reader allocated (and zeroed) before
    // reading a byte of it.
    let (frames, end) = read_all(&kept("huge-frame-claimed-no-data.raw"));
    assert_eq!(frames, 0);
    match end {
        Err(RawError::Truncated { frame, offset, .. }) => assert_eq!((frame, offset), (0, 88)),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_record_length_beyond_u64_is_a_header_error() {
    let (_, end) = read_all(&kept("record-length-overflows-u64.raw"));
    match end {
        Err(e @ RawError::Header { offset: 12, .. }) => {
            assert!(
                e.to_string()
                    .contains("4294967295x4294967295 with 16 planes"),
                "{e}"
            )
        }
        other => panic!("{other:?}"),
    }
}
