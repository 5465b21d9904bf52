//! `rig_file`: any bytes, as UTF-8 text, through what `holorig check-config` does with a rig file:
//! `holorig_config::Rig::parse` (TOML syntax, every section, path resolution, validation) and,
//! when it passes, the summary it prints. Errors are fine; panics, hangs and huge allocations
//! are not, and every error must carry a location (line and column from 1).
#![no_main]

use holorig_config::Rig;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    // check-config reads the file with read_to_string: text that is not UTF-8 never gets here.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // Relative paths in the file resolve against this (absent) directory, so file checks fail
    // cleanly instead of finding the fuzzer's own files.
    match Rig::parse(text, Path::new("/nonexistent-holorig-fuzz/rig.toml")) {
        Ok(rig) => {
            let _ = rig.summary();
        }
        Err(errors) => {
            assert!(!errors.0.is_empty(), "Rig::parse failed with no error");
            for e in &errors.0 {
                assert!(e.line >= 1 && e.column >= 1, "unlocated error: {e:?}");
            }
            let _ = errors.to_string();
        }
    }
});
