//! `holorig run` with a viewer whose position comes from a live UDP feed: positions sent as
//! text and JSON move it (seen through the control endpoint), bad ones are counted and move
//! nothing, a removed viewer ignores its feed until added back, and the figures are in the
//! metrics and the end-of-run report.

use crate::common;

use common::control_call as call;
use serde_json::json;
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

/// A small rig: an endless sim, small single-wavelength holograms, one live viewer on `port`
/// and one SLM, the control socket beside the file.
fn small_rig(port: u16) -> String {
    format!(
        "[source.sim]\nframes = 1000000\nloop_frames = 2\n\
        [fusion]\npoint_budget = 1500\n\
        [hologram]\nwidth = 48\nheight = 48\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
        [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\nlive = \"udp://127.0.0.1:{port}\"\n\
        [[slms]]\noutput = \"null\"\n\
        [control]\nenabled = true\nlisten = \"unix:control.sock\"\n"
    )
}

/// The metrics text, or an empty string while the server is not up.
fn metrics(port: u16) -> String {
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) else {
        return String::new();
    };
    let _ = write!(s, "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n");
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    text
}

use common::metric_sample as value;

/// Wait (a bounded time) until `done`, doing `step` before each look.
fn until(what: &str, mut step: impl FnMut(), mut done: impl FnMut() -> bool) {
    let t0 = Instant::now();
    loop {
        step();
        if done() {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A free UDP port on loopback: bound to port 0, then let go.
fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_live_udp_feed_moves_its_viewer() {
    let dir = common::scratch("feed-cli");
    let port = free_udp_port();
    let metrics_port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, small_rig(port)).unwrap();
    let sock_file = dir.join("control.sock");
    let sock = sock_file.as_path();
    let metrics_addr = format!("127.0.0.1:{metrics_port}");
    let child = common::run_until_control_socket(&rig, &["--metrics-addr", &metrics_addr], sock);
    let (_, v) = call(sock, "GET", "/viewers", "");
    assert_eq!(
        v[0]["position_m"],
        json!([1.0, 0.0, 1.0]),
        "the start position"
    );

    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tx.connect(("127.0.0.1", port)).unwrap();
    let send = |m: &str| {
        tx.send(m.as_bytes()).unwrap();
    };
    let at = |want: serde_json::Value| {
        move || call(sock, "GET", "/viewers", "").1[0]["position_m"] == want
    };
    until(
        "the text position applied",
        || send("0.25 -0.5 1.5\n"),
        at(json!([0.25, -0.5, 1.5])),
    );
    // Bad ones: counted, nothing moves.
    for bad in ["nan 0 1", "0 0 1000", "{\"position\": [0, 0, 1]}"] {
        send(bad);
    }
    let series = |what: &str| format!("holorig_viewer_feed_{what}_total{{viewer=\"0\"}}");
    until(
        "the bad messages counted",
        || {},
        || value(&metrics(metrics_port), &series("rejected")) == Some(3.0),
    );
    assert_eq!(
        call(sock, "GET", "/viewers", "").1[0]["position_m"],
        json!([0.25, -0.5, 1.5])
    );

    // Removed: the feed is ignored; added back: the feed moves it again.
    assert_eq!(call(sock, "DELETE", "/viewers/0", "").0, 200);
    send("0.9 0.9 0.9");
    until(
        "the message for the removed viewer ignored",
        || {},
        || value(&metrics(metrics_port), &series("ignored")) == Some(1.0),
    );
    let (_, v) = call(sock, "GET", "/viewers", "");
    assert_eq!(v[0]["active"], json!(false));
    let (code, v) = call(sock, "POST", "/viewers", r#"{"position_m": [0, 1, 1]}"#);
    assert_eq!((code, v["slot"].clone()), (201, json!(0)), "{v}");
    until(
        "the JSON position applied",
        || send(r#"{"position_m": [0.5, 0.625, 0.75], "seq": 7}"#),
        at(json!([0.5, 0.625, 0.75])),
    );
    // The metrics snapshot is refreshed every 200 ms: wait for it to show both updates.
    until(
        "both applied updates counted",
        || {},
        || value(&metrics(metrics_port), &series("applied")).is_some_and(|a| a >= 2.0),
    );
    let text = metrics(metrics_port);
    let age = value(
        &text,
        "holorig_viewer_feed_last_update_age_seconds{viewer=\"0\"}",
    )
    .expect("the age of the last update");
    assert!((0.0..60.0).contains(&age), "{age}");

    let out = common::sigterm(child);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with(&format!("viewer feed 0 (udp://127.0.0.1:{port}): ")))
        .unwrap_or_else(|| panic!("the feed's report line in {stdout}"));
    // The later JSON resends (seq 7 again) are late: rejected with the three bad ones.
    assert!(line.contains(" rejected, 1 ignored"), "{line}");
}
