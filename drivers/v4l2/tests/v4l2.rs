//! The V4L2 source's conversions on synthetic frames of both formats, and its errors on
//! devices that are not there.

use holorig_core::capture::ColorImage;
use holorig_core::pixel::rgb_to_yuv;
use holorig_v4l2::{PixelFormat, V4l2Camera, V4l2Config, V4l2Error, decode};

#[test]
fn a_missing_device_node_is_a_clear_error() {
    let e = V4l2Camera::open(&V4l2Config::mjpg_720p("/dev/video97"))
        .err()
        .unwrap();
    assert!(matches!(e, V4l2Error::NotFound { .. }));
    assert_eq!(
        e.to_string(),
        "no V4L2 device at /dev/video97: no such file"
    );
    // A node that exists but is no camera: the open or the capability query says why.
    let e = V4l2Camera::open(&V4l2Config::mjpg_720p("/dev/null"))
        .err()
        .unwrap();
    assert!(
        matches!(e, V4l2Error::Io { .. } | V4l2Error::NotCapture { .. }),
        "{e}"
    );
    assert!(e.to_string().starts_with("/dev/null: "), "{e}");
}

#[test]
fn mjpg_and_yuy2_frames_decode_to_the_colours_they_were_made_from() {
    // Four flat quadrants: red, green, blue, grey.
    let (w, h) = (32u32, 16u32);
    let colour = |u: u32, v: u32| match (u < w / 2, v < h / 2) {
        (true, true) => [220u8, 30, 30],
        (false, true) => [30, 200, 40],
        (true, false) => [20, 40, 210],
        (false, false) => [128, 128, 128],
    };
    let check = |img: &ColorImage, tol: i32| {
        assert_eq!((img.width, img.height), (w, h));
        // Away from the edges between quadrants (chroma subsampling blurs them).
        for (u, v) in [(4, 4), (27, 4), (4, 11), (27, 11)] {
            let got = img.rgb(u, v);
            let want = colour(u, v);
            for c in 0..3 {
                assert!(
                    (got[c] as i32 - want[c] as i32).abs() <= tol,
                    "({u},{v}): {got:?} vs {want:?}"
                );
            }
        }
    };

    let rgb: Vec<u8> = (0..h)
        .flat_map(|v| (0..w).flat_map(move |u| colour(u, v)))
        .collect();
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 90)
        .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    let mut img = ColorImage::default();
    decode(PixelFormat::Mjpg, &jpeg, w, h, 0, &mut img).unwrap();
    check(&img, 8);

    let mut yuy2 = Vec::new();
    for v in 0..h {
        for pair in 0..w / 2 {
            let a = rgb_to_yuv(colour(2 * pair, v));
            let b = rgb_to_yuv(colour(2 * pair + 1, v));
            yuy2.extend_from_slice(&[a[0], a[1], b[0], a[2]]);
        }
    }
    decode(PixelFormat::Yuy2, &yuy2, w, h, 0, &mut img).unwrap();
    check(&img, 3);
    // A short YUY2 buffer (a frame the driver cut) is an error, not a read past the end.
    assert!(decode(PixelFormat::Yuy2, &yuy2[..100], w, h, 0, &mut img).is_err());
}
