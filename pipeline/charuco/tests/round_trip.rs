//! Each board's printed image, detected by the OpenCV detector: every corner found, with the id
//! and position the board geometry gives.

use holorig_charuco::texture::board_images;
use holorig_charuco::{BoardDetector, GreyImage, OpencvDetector, Target};
use holorig_core::camera::Intrinsics;
use std::path::Path;

fn cuboid() -> Target {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/boards/cuboid.toml");
    Target::from_file(&path).expect("the shipped board file is valid")
}

#[test]
fn every_board_image_detects_with_its_ids_and_corner_positions() {
    let target = cuboid();
    let detector = OpencvDetector::new(target.clone()).expect("detector");
    let images = board_images(&target, 0.0025).expect("drawn");
    assert_eq!(images.len(), target.boards.len());
    let margin = 40u32;
    for img in &images {
        let b = &target.boards[img.board];
        // White quiet zone around the print, as on the box.
        let (w, h) = (img.image.width + 2 * margin, img.image.height + 2 * margin);
        let mut padded = GreyImage {
            width: w,
            height: h,
            data: vec![255; (w * h) as usize],
        };
        for y in 0..img.image.height {
            let src = &img.image.data[(y * img.image.width) as usize..][..img.image.width as usize];
            let at = ((y + margin) * w + margin) as usize;
            padded.data[at..at + src.len()].copy_from_slice(src);
        }
        let k = Intrinsics::pinhole(w, h, 1000.0, 1000.0, w as f64 / 2.0, h as f64 / 2.0);
        let det = detector.detect(&padded, &k).expect("detect");
        assert_eq!(
            det.markers as u32,
            b.spec.marker_count(),
            "board {}",
            img.board
        );
        let ids: Vec<u32> = det.corners.iter().map(|c| c.id).collect();
        let want: Vec<u32> = (0..b.spec.corner_count())
            .map(|i| b.first_corner_id + i)
            .collect();
        assert_eq!(ids, want, "board {}", img.board);
        let mut worst: f64 = 0.0;
        for c in &det.corners {
            let (_, local) = target.locate(c.id).expect("known id");
            let xy = b.spec.corner_position(local).expect("in range");
            // Board metres to pixel-centre coordinates of the padded image.
            let u = xy[0] / img.pixel_m + margin as f64 - 0.5;
            let v = xy[1] / img.pixel_m + margin as f64 - 0.5;
            worst = worst.max((c.pixel[0] - u).hypot(c.pixel[1] - v));
        }
        println!(
            "board {}: {} corners, worst {worst:.4} px",
            img.board,
            det.corners.len()
        );
        assert!(
            worst < 0.05,
            "board {}: worst corner error {worst} px",
            img.board
        );
    }
}
