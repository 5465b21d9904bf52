//! Every input the `http_request` fuzz target (fuzz/) found is replayed here through the same
//! in-memory server: it is answered in HTTP or closed, never a panic.

use holorig_http::{InMemory, Limits, Request, Response};
use std::sync::Arc;
use std::time::Duration;

#[test]
fn every_fuzz_finding_is_answered_or_closed() {
    let dir = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fuzz-regressions/http_request"
    );
    let limits = Limits {
        head_timeout: Duration::from_millis(200),
        request_timeout: Duration::from_millis(500),
        ..Limits::default()
    };
    let echo = |r: &Request| Response::text(200, format!("{} {}\n", r.method, r.path));
    let server = InMemory::new(limits, Arc::new(echo)).expect("in-memory server");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).expect("the regression inputs") {
        let path = entry.expect("entry").path();
        let input = std::fs::read(&path).expect("input");
        let answer = server.exchange(&input);
        assert!(
            answer.is_empty()
                || answer.starts_with(b"HTTP/1.1 ")
                || answer.starts_with(b"HTTP/1.0 "),
            "{}: {:?}",
            path.display(),
            String::from_utf8_lossy(&answer)
        );
        n += 1;
    }
    assert!(n >= 1, "no inputs in {dir}");
}
