//! Renders frames of one virtual camera and prints how long each took (a profiling aid).
use holorig_core::capture::Capture;
use holorig_sim::{RigConfig, SimRig};

fn main() {
    let color = std::env::args().nth(1).as_deref() != Some("depth");
    let mut cfg = RigConfig::default();
    if !color {
        cfg.color_resolution = None;
    }
    let rig = SimRig::standard(cfg).expect("rig");
    let mut dev = rig.device(0);
    let mut c = Capture::default();
    for n in 0..3 {
        let t = std::time::Instant::now();
        dev.render(n, &mut c);
        println!("frame {n}: {:?}", t.elapsed());
    }
}
