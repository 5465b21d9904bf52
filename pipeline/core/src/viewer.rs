//! The one rule for a viewer's position, whichever path sets it: the rig file, the control
//! endpoint, a live position feed, or the viewer table a CGH host mirrors.

/// Largest coordinate of a viewer's position, metres from the world origin: a rig is a few
/// metres across, anything farther is a fault of whoever sent it.
pub const MAX_VIEWER_COORDINATE_M: f64 = 100.0;

/// Why a viewer position is refused.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PositionError {
    /// A NaN or infinite coordinate.
    #[error("coordinate {index} ({}) is {value}, not finite", AXES[*index])]
    NotFinite {
        /// The coordinate: 0 x, 1 y, 2 z.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A coordinate beyond [`MAX_VIEWER_COORDINATE_M`].
    #[error("coordinate {index} ({}) is {value} m, beyond {MAX_VIEWER_COORDINATE_M} m of the world origin", AXES[*index])]
    TooFar {
        /// The coordinate: 0 x, 1 y, 2 z.
        index: usize,
        /// Its value, metres.
        value: f64,
    },
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Check a viewer position, world metres: every coordinate finite and within
/// [`MAX_VIEWER_COORDINATE_M`] of the origin.
pub fn check_viewer_position(p: [f64; 3]) -> Result<(), PositionError> {
    for (index, &value) in p.iter().enumerate() {
        if !value.is_finite() {
            return Err(PositionError::NotFinite { index, value });
        }
        if value.abs() > MAX_VIEWER_COORDINATE_M {
            return Err(PositionError::TooFar { index, value });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_are_finite_and_within_reach_or_refused_naming_the_coordinate() {
        assert_eq!(check_viewer_position([0.8, -0.1, 1.2]), Ok(()));
        assert_eq!(check_viewer_position([100.0, -100.0, 0.0]), Ok(()));
        let e = check_viewer_position([0.0, f64::NAN, 0.0]).unwrap_err();
        assert!(matches!(e, PositionError::NotFinite { index: 1, .. }));
        assert_eq!(e.to_string(), "coordinate 1 (y) is NaN, not finite");
        let e = check_viewer_position([0.0, 0.0, -100.5]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "coordinate 2 (z) is -100.5 m, beyond 100 m of the world origin"
        );
        assert!(check_viewer_position([f64::INFINITY, 0.0, 0.0]).is_err());
    }
}
