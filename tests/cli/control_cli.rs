//! `holorig run` with `[control]` in the rig file: a viewer added into the idle slot of a spare
//! SLM, one removed, added back and moved through the socket while the pipeline runs; the
//! socket file goes when the run ends.

use crate::common;

use common::control_call as call;
use serde_json::json;

/// A small rig: an endless sim, small single-wavelength holograms, one viewer and two SLMs
/// (the second an idle slot), the control socket beside the file.
const SMALL: &str = "[source.sim]\nframes = 1000000\nloop_frames = 2\n\
    [fusion]\npoint_budget = 1500\n\
    [hologram]\nwidth = 48\nheight = 48\nwavelengths_m = [520e-9]\ndistance_m = 0.02\n\
    [[viewers]]\nposition_m = [1.0, 0.0, 1.0]\n\
    [[slms]]\noutput = \"null\"\n[[slms]]\noutput = \"null\"\n\
    [control]\nenabled = true\nlisten = \"unix:control.sock\"\n";

#[test]
fn viewers_are_removed_added_and_moved_through_the_control_socket() {
    let dir = common::scratch("control-cli");
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, SMALL).unwrap();
    let sock = dir.join("control.sock");
    let child = common::run_until_control_socket(&rig, &["--no-metrics"], &sock);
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
    common::sigterm(child);
    assert!(!sock.exists(), "the control socket is removed at the end");
}
