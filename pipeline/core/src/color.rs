//! sRGB transfer functions (IEC 61966-2-1).

/// An 8-bit sRGB value to linear intensity in [0, 1].
pub fn srgb_to_linear(c: u8) -> f32 {
    let x = c as f32 / 255.0;
    if x <= 0.04045 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

/// A linear intensity (clamped to [0, 1]) to sRGB in [0, 1].
pub fn linear_to_srgb(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.0031308 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// Colour channel (0 = red, 1 = green, 2 = blue) that drives a wavelength in metres: red from
/// 590 nm, green from 495 nm, blue below.
pub fn channel_of(wavelength_m: f64) -> usize {
    if wavelength_m >= 590e-9 {
        0
    } else if wavelength_m >= 495e-9 {
        1
    } else {
        2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_end_points() {
        assert_eq!(srgb_to_linear(0), 0.0);
        assert!((srgb_to_linear(255) - 1.0).abs() < 1e-6);
        for c in [1u8, 10, 100, 200] {
            let back = linear_to_srgb(srgb_to_linear(c) as f64) * 255.0;
            assert!((back - c as f64).abs() < 1e-3, "{c}: {back}");
        }
    }
}
