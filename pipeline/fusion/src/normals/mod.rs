//! Point normals, two ways:
//!
//! - [`grid`]: fast, per camera on the organised depth grid (what the real-time path uses);
//! - [`paper`]: the paper's method on an unorganised (fused, world-frame) cloud: N = 10 nearest
//!   neighbours, their Delaunay triangulation, the mean normal of the query point's 1-ring. A
//!   reference, much slower.
//!
//! Both give unit normals facing the capturing camera, zero where unknown, never NaN.

pub mod grid;
pub mod paper;

pub use grid::{GridNormalConfig, GridNormalScratch, grid_normals};
pub use paper::{PaperNormalConfig, PaperNormals, View};

/// Sim frames with ground truth, shared by the tests of the normals, the regularisation and the
/// density measure.
#[cfg(test)]
pub(crate) mod test_frames {
    use crate::frame::{CameraFrame, Status};
    use crate::unproject::{CameraModel, unproject};
    use glam::Vec3;
    use holorig_core::capture::Capture;
    use holorig_sim::scene::ID_OBJECT;
    use holorig_sim::{DepthNoise, Pacing, RigConfig, SimRig};

    /// One unprojected sim frame, the background removed with the ground truth (as the
    /// preprocessing would), and the true normals in the camera frame (zero off the object).
    pub(crate) struct SimFrame {
        pub frame: CameraFrame,
        pub truth: Vec<Vec3>,
    }

    /// Frame 0 of camera `camera` under `noise`.
    pub(crate) fn sim_frame(camera: usize, noise: DepthNoise) -> SimFrame {
        let config = RigConfig {
            noise,
            pacing: Pacing::AsFastAsPossible,
            color_resolution: None,
            ..RigConfig::default()
        };
        let rig = SimRig::standard(config).expect("the sim rig needs the shared calibration");
        let mut dev = rig.device(camera);
        let mut cap = Capture::default();
        dev.render(0, &mut cap);
        let gt = dev.ground_truth(0);
        let model = CameraModel::new(&rig.calibration, &rig.cameras[camera].depth_to_world);
        let mut frame = CameraFrame::default();
        unproject(&model, camera, &cap.depth, (0.1, 2.5), &mut frame);
        let to_cam = model.depth_to_world.rotation.transpose();
        let mut truth = vec![Vec3::ZERO; frame.len()];
        for (i, s) in frame.status.iter_mut().enumerate() {
            if gt.ids[i] == ID_OBJECT {
                truth[i] = (to_cam * gt.normals_world[i]).as_vec3();
            } else if *s == Status::Kept {
                *s = Status::Background;
            }
        }
        SimFrame { frame, truth }
    }

    /// Mean angle (deg) between `normals` and the truth over the kept object pixels that have
    /// a normal, and the fraction of kept object pixels that have one.
    pub(crate) fn angle_error(f: &SimFrame, normals: &[Vec3]) -> (f64, f64) {
        let (mut sum, mut with, mut kept) = (0.0, 0usize, 0usize);
        for ((n, t), s) in normals.iter().zip(&f.truth).zip(&f.frame.status) {
            if *s != Status::Kept || *t == Vec3::ZERO {
                continue;
            }
            kept += 1;
            if *n != Vec3::ZERO {
                sum += (n.dot(*t).clamp(-1.0, 1.0) as f64).acos().to_degrees();
                with += 1;
            }
        }
        (sum / with.max(1) as f64, with as f64 / kept.max(1) as f64)
    }
}
