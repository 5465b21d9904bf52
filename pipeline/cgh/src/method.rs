//! The choices a hologram is computed with, named once for the rig file, `holorig cgh`, the
//! benchmarks and the pipeline. Each has its rig-file spelling (serde) and [`std::str::FromStr`]
//! for command lines.

use crate::Zone;
use serde::Deserialize;
use std::fmt;
use std::str::FromStr;

/// Implements `name()`, `NAMES`, `ALL`, `Display` and `FromStr` from one table of spellings.
macro_rules! named {
    ($ty:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $ty {
            /// Every value, in documentation order.
            pub const ALL: &'static [$ty] = &[$($ty::$variant),+];
            /// Every value's spelling, in the order of [`Self::ALL`].
            pub const NAMES: &'static [&'static str] = &[$($name),+];

            /// The spelling used in rig files and on the command line.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $ty {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }

        impl FromStr for $ty {
            type Err = UnknownName;

            fn from_str(s: &str) -> Result<Self, UnknownName> {
                match s {
                    $($name => Ok($ty::$variant),)+
                    _ => Err(UnknownName {
                        given: s.to_string(),
                        expected: Self::NAMES,
                    }),
                }
            }
        }
    };
}

/// A spelling that names no value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown value {given:?}, expected one of {}", expected.join(", "))]
pub struct UnknownName {
    /// What was given.
    pub given: String,
    /// What would have been accepted.
    pub expected: &'static [&'static str],
}

/// How a field is computed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The f64 direct sum of the Fresnel model ([`crate::reference_field`]): exact up to f64
    /// rounding, slow; the yardstick.
    Reference,
    /// The separable f32 Fresnel point-source CGH ([`crate::FresnelCgh`]).
    #[default]
    Fast,
    /// The same field as tiled complex matrix products (`GemmCgh`, the `gemm` feature).
    Gemm,
    /// Wavefront recording plane ([`crate::WrpCgh`]): approximate, knob its plane's distance.
    Wrp,
    /// Layer-based angular spectrum ([`crate::LayerCgh`]): approximate, knob its layer count.
    Layers,
    /// The fastest of the others (and their knobs) whose measured error on the scene stays within
    /// a PSNR budget ([`crate::AutoEngine`]).
    Auto,
}

named!(Method {
    Reference => "reference",
    Fast => "fast",
    Gemm => "gemm",
    Wrp => "wrp",
    Layers => "layers",
    Auto => "auto",
});

impl Method {
    /// Whether this build computes it (the GEMM method needs the `gemm` feature).
    pub fn built(self) -> bool {
        self != Self::Gemm || cfg!(feature = "gemm")
    }
}

/// Which points are dropped before the CGH.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cull {
    /// Keep every point.
    None,
    /// Drop points whose normal does not face the hologram, n_z >= 0 (paper eq. 6).
    #[default]
    Backface,
    /// Drop points hidden behind nearer points ([`crate::OcclusionCull`]).
    Occlusion,
    /// Back-face, then occlusion.
    All,
}

named!(Cull {
    None => "none",
    Backface => "backface",
    Occlusion => "occlusion",
    All => "all",
});

impl Cull {
    /// The back-face rule is on.
    pub fn backface(self) -> bool {
        matches!(self, Self::Backface | Self::All)
    }

    /// The occlusion rule is on.
    pub fn occlusion(self) -> bool {
        matches!(self, Self::Occlusion | Self::All)
    }
}

/// How a complex field becomes SLM drive levels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Encoding {
    /// arg(field) through a phase LUT ([`crate::encode_phase_only`]).
    #[default]
    Phase,
    /// Re{field x conj(reference wave)}, normalised, through an amplitude LUT
    /// ([`crate::encode_amplitude`]).
    Amplitude,
    /// Two phases per sample on a checkerboard ([`crate::encode_double_phase`]).
    DoublePhase,
}

named!(Encoding {
    Phase => "phase",
    Amplitude => "amplitude",
    DoublePhase => "double-phase",
});

named!(Zone {
    Nyquist => "nyquist",
    Full => "full",
});

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_parses_back_to_its_value() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(*m));
        }
        for c in Cull::ALL {
            assert_eq!(c.name().parse::<Cull>(), Ok(*c));
        }
        for e in Encoding::ALL {
            assert_eq!(e.name().parse::<Encoding>(), Ok(*e));
        }
        for z in Zone::ALL {
            assert_eq!(z.name().parse::<Zone>(), Ok(*z));
        }
        let e = "wrpp".parse::<Method>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown value \"wrpp\", expected one of reference, fast, gemm, wrp, layers, auto"
        );
    }
}
