//! `recording`: open any bytes as a recording (holorig-k4a-record's `Recording`), read every
//! capture with payloads and decode it: errors are fine, panics, hangs and huge allocations are
//! not.
#![no_main]

use holorig_k4a_record::{Decoder, RawCapture, Recording};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(mut rec) = Recording::open(std::io::Cursor::new(data)) else {
        return;
    };
    let _ = rec.calibration();
    let decoder = Decoder::new(rec.info());
    let mut raw = RawCapture::default();
    let mut out = holorig_core::capture::Capture::default();
    // Each capture consumes at least one block, so this ends; the bound is a second guard.
    for _ in 0..10_000 {
        match rec.next_raw(&mut raw, true) {
            Ok(true) => {
                let _ = decoder.decode(&raw, &mut out);
            }
            Ok(false) | Err(_) => break,
        }
    }
});
