//! Value parsers the commands share: the library's named enums (`Method`, `Zone`, ...), whose
//! spellings clap lists and completes, and hologram sizes.

use clap::builder::{PossibleValuesParser, TypedValueParser};
use std::str::FromStr;

/// A parser accepting exactly `names`, each parsed by `T::from_str`.
pub fn named<T>(names: &'static [&'static str]) -> impl TypedValueParser<Value = T>
where
    T: FromStr + Clone + Send + Sync + 'static,
    T::Err: std::fmt::Display,
{
    PossibleValuesParser::new(names).try_map(|s| s.parse::<T>().map_err(|e| e.to_string()))
}

/// "1920x1080" to (1920, 1080) pixels.
pub fn resolution(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("bad resolution {s:?}: expected WIDTHxHEIGHT, e.g. 1920x1080");
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w: u32 = w.trim().parse().map_err(|_| bad())?;
    let h: u32 = h.trim().parse().map_err(|_| bad())?;
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok((w, h))
}

/// "1920x1080@8e-6" to a hologram grid (pitch in metres, under a millimetre).
pub fn geometry(s: &str) -> Result<holorig_cgh::HologramGeometry, String> {
    let bad = || format!("bad geometry {s:?}: expected WIDTHxHEIGHT@PITCH_M, e.g. 1920x1080@8e-6");
    let (size, pitch) = s.split_once('@').ok_or_else(bad)?;
    let (width, height) = resolution(size).map_err(|_| bad())?;
    let pitch_m: f64 = pitch.trim().parse().map_err(|_| bad())?;
    if !(pitch_m > 0.0 && pitch_m < 1e-3) {
        return Err(bad());
    }
    Ok(holorig_cgh::HologramGeometry {
        width,
        height,
        pitch_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolution_strings() {
        assert_eq!(resolution("1920x1080"), Ok((1920, 1080)));
        assert_eq!(resolution("256X128"), Ok((256, 128)));
        for bad in [
            "", "1920", "1920x", "x1080", "0x10", "10x0", "-1x5", "1.5x2", "axb",
        ] {
            assert!(resolution(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn geometry_strings() {
        let g = geometry("960x540@8e-6").expect("valid");
        assert_eq!((g.width, g.height, g.pitch_m), (960, 540, 8e-6));
        for bad in [
            "960x540",
            "960x540@0",
            "960x540@1e-2",
            "0x5@8e-6",
            "axb@8e-6",
        ] {
            assert!(geometry(bad).is_err(), "{bad:?}");
        }
    }
}
