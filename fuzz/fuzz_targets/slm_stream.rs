//! `slm_stream`: any bytes as a raw SLM stream file (`holorig_slm::raw::RawReader`, the
//! `HRSLMRAW` layout `RawSink` writes: header, then one record of every plane per frame), every
//! frame read. `RawReader` opens a path, so each input is written to one file in a private
//! directory (under /dev/shm when there is one) first. Errors are fine; panics, hangs and huge
//! allocations are not.
#![no_main]

use holorig_core::slm::SlmFrame;
use holorig_slm::raw::RawReader;
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

fn scratch() -> &'static PathBuf {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let base = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        let dir = base.join(format!("holorig-fuzz-slm-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("the scratch directory");
        dir.join("stream.raw")
    })
}

fuzz_target!(|data: &[u8]| {
    let path = scratch();
    std::fs::write(path, data).expect("writing the input");
    let mut reader = match RawReader::open(path) {
        Ok(r) => r,
        Err(e) => {
            std::hint::black_box(e.to_string());
            return;
        }
    };
    let mut frame = SlmFrame::default();
    // Each frame consumes at least 16 bytes, so this ends; the bound is a second guard.
    for _ in 0..100_000 {
        match reader.read_into(&mut frame) {
            Ok(true) => {
                assert_eq!(frame.planes.len(), reader.wavelengths_nm.len());
                let n = frame.width as usize * frame.height as usize;
                assert!(frame.planes.iter().all(|p| p.len() == n));
            }
            Ok(false) => break,
            Err(e) => {
                std::hint::black_box(e.to_string());
                break;
            }
        }
    }
});
