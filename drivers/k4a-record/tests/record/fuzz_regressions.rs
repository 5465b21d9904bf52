//! Replays every input under tests/fuzz-regressions/ (minimised fuzzer finds, and seeds) through
//! the fuzz target's path: open, calibration, every capture read and decoded. Must not panic.

use holorig_k4a_record::{Decoder, RawCapture, Recording};

#[test]
fn every_kept_input_reads_or_errors() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("the regression folder") {
        let bytes = std::fs::read(entry.unwrap().path()).unwrap();
        n += 1;
        let Ok(mut rec) = Recording::open(std::io::Cursor::new(bytes)) else {
            continue;
        };
        let _ = rec.calibration();
        let dec = Decoder::new(rec.info());
        let (mut raw, mut cap) = (RawCapture::default(), Default::default());
        for _ in 0..10_000 {
            match rec.next_raw(&mut raw, true) {
                Ok(true) => {
                    let _ = dec.decode(&raw, &mut cap);
                }
                _ => break,
            }
        }
    }
    assert!(n >= 1);
}
