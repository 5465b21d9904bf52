//! `holorig run` with `[control]` in the rig file: a viewer added into the idle slot of a spare
//! SLM, one removed, added back and moved through the socket while the pipeline runs; the
//! socket file goes when the run ends.

use serde_json::{Value, json};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A small rig: an endless sim, small single-wavelength holograms, one viewer and two SLMs
/// (the second an idle slot), the control socket beside the file.
const SMALL: &str = "[source.sim]\nframes = 1000000\n\
    [fusion]\npoint_budget = 1500\n\
    [hologram]\nwidth = 48\nheight = 48\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
    [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
    [[slms]]\noutput = \"null\"\n[[slms]]\noutput = \"null\"\n\
    [control]\nenabled = true\nlisten = \"unix:control.sock\"\n";

/// One request over the socket: the status code and the JSON body.
fn call(sock: &std::path::Path, method: &str, path: &str, body: &str) -> (u16, Value) {
    let mut s = UnixStream::connect(sock).expect("connect to the control socket");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("a response");
    let code = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (code, serde_json::from_str(body).expect("a JSON body"))
}

#[test]
fn viewers_are_removed_added_and_moved_through_the_control_socket() {
    let dir = std::env::temp_dir().join(format!("holorig-control-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, SMALL).unwrap();
    let sock = dir.join("control.sock");
    let child = Command::new(env!("CARGO_BIN_EXE_holorig"))
        .arg("run")
        .arg("--config")
        .arg(&rig)
        .args(["--duration", "60", "--no-metrics", "--no-status"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start holorig run");
    let t0 = Instant::now();
    while !sock.exists() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no control socket");
        std::thread::sleep(Duration::from_millis(50));
    }
    let (code, v) = call(&sock, "GET", "/viewers", "");
    assert_eq!(code, 200);
    assert_eq!(
        v,
        json!([
            {"slot": 0, "active": true, "position_m": [1.0, 0.0, 1.0]},
            {"slot": 1, "active": false, "position_m": [0.0, 0.0, 0.0]}
        ])
    );
    // The spare SLM takes a new viewer; then both are taken.
    let (code, v) = call(&sock, "POST", "/viewers", r#"{"position_m": [0, 1, 1]}"#);
    assert_eq!((code, v["slot"].clone()), (201, json!(1)), "{v}");
    let (code, v) = call(&sock, "POST", "/viewers", r#"{"position_m": [0, 1, 1]}"#);
    assert_eq!((code, v["field"].clone()), (409, json!("slot")), "{v}");
    assert_eq!(call(&sock, "DELETE", "/viewers/0", "").0, 200);
    let (code, v) = call(&sock, "POST", "/viewers", r#"{"position_m": [0, 1, 1]}"#);
    assert_eq!((code, v["slot"].clone()), (201, json!(0)), "{v}");
    let (code, _) = call(
        &sock,
        "PUT",
        "/viewers/0",
        r#"{"position_m": [0.5, 0.5, 1.5]}"#,
    );
    assert_eq!(code, 200);
    let (code, v) = call(
        &sock,
        "PUT",
        "/viewers/0",
        r#"{"position_m": [0.5, "x", 1.5]}"#,
    );
    assert_eq!((code, v["field"].clone()), (400, json!("position_m")));
    let (_, v) = call(&sock, "GET", "/viewers", "");
    assert_eq!(v[0]["position_m"], json!([0.5, 0.5, 1.5]));

    // SIGTERM ends the run cleanly; the socket file goes with it.
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success(), "kill -TERM");
    let out = child.wait_with_output().expect("wait");
    assert!(out.status.success(), "{:?}", out.status);
    assert!(!sock.exists(), "the control socket is removed at the end");
    let _ = std::fs::remove_dir_all(&dir);
}
