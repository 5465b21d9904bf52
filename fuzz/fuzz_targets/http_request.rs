//! `http_request`: any bytes as one client's side of a connection to the rig's HTTP endpoints
//! (`holorig_http`: hyper's parser with the endpoints' limits, in memory), answered by a
//! handler that reads what the metrics and control endpoints read (method, path, headers,
//! body). Errors are answers; a panic, a hang past the limits or an answer that is not HTTP is
//! a finding (hyper answers an HTTP/1.0 request in HTTP/1.0).
#![no_main]

use holorig_http::{InMemory, Limits, Request, Response};
use libfuzzer_sys::fuzz_target;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

fn server() -> &'static InMemory {
    static SERVER: OnceLock<InMemory> = OnceLock::new();
    SERVER.get_or_init(|| {
        let limits = Limits {
            // Short: an input that stops mid-request closes at its end anyway.
            head_timeout: Duration::from_millis(200),
            request_timeout: Duration::from_millis(500),
            ..Limits::default()
        };
        let handler = |r: &Request| {
            let auth = r.header("authorization").unwrap_or("").len();
            Response::text(
                200,
                format!("{} {} {} {auth}\n", r.method, r.path, r.body.len()),
            )
        };
        InMemory::new(limits, Arc::new(handler)).expect("the in-memory server")
    })
}

fuzz_target!(|data: &[u8]| {
    let answer = server().exchange(data);
    assert!(
        answer.is_empty() || answer.starts_with(b"HTTP/1.1 ") || answer.starts_with(b"HTTP/1.0 "),
        "{:?}",
        String::from_utf8_lossy(&answer)
    );
});
