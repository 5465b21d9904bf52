//! `ply`: any bytes through `holorig_core::ply::read_ply` and, when they parse, what the app does
//! with the result: the reader's documented shape (one colour and one normal per vertex, every
//! face index in range, every coordinate finite) is checked, and a mesh with faces is turned
//! into the synthetic rig's scene (`holorig_sim::Scene::from_ply`, as `source.sim.mesh` does),
//! building its bounding-volume hierarchy. Errors are fine; panics, hangs and huge allocations
//! are not.
#![no_main]

use holorig_core::ply::read_ply;
use holorig_sim::Scene;
use holorig_sim::scene::Motion;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(ply) = read_ply(data, "fuzz.ply") else {
        return;
    };
    let cloud = &ply.cloud;
    let n = cloud.positions.len();
    assert_eq!(cloud.colors.len(), n, "one colour per vertex");
    assert_eq!(cloud.normals.len(), n, "one normal per vertex");
    assert!(
        cloud.positions.iter().all(|p| p.is_finite()),
        "a non-finite position got through"
    );
    assert!(
        ply.faces.iter().flatten().all(|&i| (i as usize) < n),
        "a face index out of range got through"
    );
    if !ply.faces.is_empty() {
        let scene = Scene::from_ply(&ply, 1.0, Motion::default());
        let _ = scene.object_bounds(0.0);
    }
});
