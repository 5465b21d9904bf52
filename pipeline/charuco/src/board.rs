//! The target's geometry: ChArUco boards (planar, or on the faces of a box), their corner ids
//! and 3D corner positions, and the board file (TOML) that describes them.
//!
//! Board frame (2D, metres): origin at the board's top-left corner as printed, x along its
//! rows to the right, y down. A board of `cols x rows` squares has `(cols - 1) * (rows - 1)`
//! inner corners; corner ids follow OpenCV's numbering within a board (row by row from the
//! printed top-left inner corner), offset so that ids are unique over the whole target.
//!
//! Target frame: a planar board's own frame (z into the board), or the box frame of
//! [`holorig_core::cuboid`] for a cuboid, metres.

use glam::DVec3;
use holorig_core::cuboid::CuboidFace;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a board description was refused.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// Malformed TOML, an unknown key or a value of the wrong type (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range.
    #[error("{path}: {field}: {message}")]
    Value {
        /// The file (or `flags` for a board given on the command line).
        path: String,
        /// The field, e.g. `board[1].dictionary`.
        field: String,
        /// What is wrong.
        message: String,
    },
}

/// The predefined ArUco dictionaries, by OpenCV's names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Dictionary {
    /// OpenCV's `DICT_4X4_50`.
    Dict4x4_50,
    /// OpenCV's `DICT_4X4_100`.
    Dict4x4_100,
    /// OpenCV's `DICT_4X4_250`.
    Dict4x4_250,
    /// OpenCV's `DICT_4X4_1000`.
    Dict4x4_1000,
    /// OpenCV's `DICT_5X5_50`.
    Dict5x5_50,
    /// OpenCV's `DICT_5X5_100`.
    Dict5x5_100,
    /// OpenCV's `DICT_5X5_250`.
    Dict5x5_250,
    /// OpenCV's `DICT_5X5_1000`.
    Dict5x5_1000,
    /// OpenCV's `DICT_6X6_50`.
    Dict6x6_50,
    /// OpenCV's `DICT_6X6_100`.
    Dict6x6_100,
    /// OpenCV's `DICT_6X6_250`.
    Dict6x6_250,
    /// OpenCV's `DICT_6X6_1000`.
    Dict6x6_1000,
    /// OpenCV's `DICT_7X7_50`.
    Dict7x7_50,
    /// OpenCV's `DICT_7X7_100`.
    Dict7x7_100,
    /// OpenCV's `DICT_7X7_250`.
    Dict7x7_250,
    /// OpenCV's `DICT_7X7_1000`.
    Dict7x7_1000,
    /// OpenCV's `DICT_ARUCO_ORIGINAL`.
    ArucoOriginal,
}

impl Dictionary {
    /// All of them, in OpenCV's enumeration order (`PredefinedDictionaryType`).
    pub const ALL: [Dictionary; 17] = [
        Dictionary::Dict4x4_50,
        Dictionary::Dict4x4_100,
        Dictionary::Dict4x4_250,
        Dictionary::Dict4x4_1000,
        Dictionary::Dict5x5_50,
        Dictionary::Dict5x5_100,
        Dictionary::Dict5x5_250,
        Dictionary::Dict5x5_1000,
        Dictionary::Dict6x6_50,
        Dictionary::Dict6x6_100,
        Dictionary::Dict6x6_250,
        Dictionary::Dict6x6_1000,
        Dictionary::Dict7x7_50,
        Dictionary::Dict7x7_100,
        Dictionary::Dict7x7_250,
        Dictionary::Dict7x7_1000,
        Dictionary::ArucoOriginal,
    ];

    /// OpenCV's value of this dictionary in `cv::aruco::PREDEFINED_DICTIONARY_NAME`.
    pub fn opencv_id(self) -> i32 {
        self as i32
    }

    /// OpenCV's name, e.g. `DICT_5X5_250`.
    pub fn name(self) -> &'static str {
        if self == Dictionary::ArucoOriginal {
            return "DICT_ARUCO_ORIGINAL";
        }
        const NAMES: [&str; 16] = [
            "DICT_4X4_50",
            "DICT_4X4_100",
            "DICT_4X4_250",
            "DICT_4X4_1000",
            "DICT_5X5_50",
            "DICT_5X5_100",
            "DICT_5X5_250",
            "DICT_5X5_1000",
            "DICT_6X6_50",
            "DICT_6X6_100",
            "DICT_6X6_250",
            "DICT_6X6_1000",
            "DICT_7X7_50",
            "DICT_7X7_100",
            "DICT_7X7_250",
            "DICT_7X7_1000",
        ];
        NAMES[self as usize]
    }

    /// The dictionary called `name` (OpenCV's spelling, case-insensitive).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|d| d.name().eq_ignore_ascii_case(name))
    }

    /// How many markers it holds.
    pub fn len(self) -> u32 {
        if self == Dictionary::ArucoOriginal {
            return 1024;
        }
        [50, 100, 250, 1000][self as usize % 4]
    }

    /// Always false: every dictionary holds markers (for clippy's `len` rule).
    pub fn is_empty(self) -> bool {
        false
    }
}

/// One ChArUco board as printed.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardSpec {
    /// Squares along the board's x (columns) and y (rows).
    pub squares: [u32; 2],
    /// Edge of a chessboard square, metres.
    pub square_size_m: f64,
    /// Edge of a marker (inside a white square), metres.
    pub marker_size_m: f64,
    /// The marker dictionary.
    pub dictionary: Dictionary,
    /// Id of the board's first marker in the dictionary (markers take consecutive ids).
    pub first_marker_id: u32,
}

impl BoardSpec {
    /// Inner corners along x and y.
    pub fn inner_corners(&self) -> [u32; 2] {
        [
            self.squares[0].saturating_sub(1),
            self.squares[1].saturating_sub(1),
        ]
    }

    /// Number of inner corners (ChArUco corners).
    pub fn corner_count(&self) -> u32 {
        let [a, b] = self.inner_corners();
        a * b
    }

    /// Number of markers (one per white square).
    pub fn marker_count(&self) -> u32 {
        self.squares[0] * self.squares[1] / 2
    }

    /// Printed size (width, height), metres.
    pub fn size_m(&self) -> [f64; 2] {
        [
            self.squares[0] as f64 * self.square_size_m,
            self.squares[1] as f64 * self.square_size_m,
        ]
    }

    /// Board-frame position (x right, y down from the printed top-left, metres) of the
    /// board's corner `local` (0-based, OpenCV's numbering within the board).
    pub fn corner_position(&self, local: u32) -> Option<[f64; 2]> {
        let [nx, _] = self.inner_corners();
        if local >= self.corner_count() {
            return None;
        }
        let (cx, cy) = (local % nx, local / nx);
        let s = self.square_size_m;
        Some([(cx + 1) as f64 * s, (cy + 1) as f64 * s])
    }

    fn check(&self, path: &str, field: &str) -> Result<(), BoardError> {
        let err = |sub: &str, message: String| BoardError::Value {
            path: path.to_string(),
            field: format!("{field}{sub}"),
            message,
        };
        if self.squares[0] < 2
            || self.squares[1] < 2
            || self.squares[0] > 100
            || self.squares[1] > 100
        {
            return Err(err(
                "squares",
                format!("{:?}: each count must be in 2..=100", self.squares),
            ));
        }
        if !(self.square_size_m.is_finite() && self.square_size_m > 0.0) {
            return Err(err(
                "square_size_m",
                format!("{} is not a positive length", self.square_size_m),
            ));
        }
        if !(self.marker_size_m.is_finite()
            && self.marker_size_m > 0.0
            && self.marker_size_m < self.square_size_m)
        {
            return Err(err(
                "marker_size_m",
                format!(
                    "{} must be positive and smaller than the square ({})",
                    self.marker_size_m, self.square_size_m
                ),
            ));
        }
        let end = self.first_marker_id as u64 + self.marker_count() as u64;
        if end > self.dictionary.len() as u64 {
            return Err(err(
                "first_marker_id",
                format!(
                    "markers {}..{} do not fit in {} ({} markers)",
                    self.first_marker_id,
                    end,
                    self.dictionary.name(),
                    self.dictionary.len()
                ),
            ));
        }
        Ok(())
    }
}

/// The box of a cuboid target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CuboidSpec {
    /// Edge lengths along the box frame's x, y, z, metres.
    pub size_m: [f64; 3],
}

/// A board as written in a board file (the dictionary by name, checked when the target is
/// built, so that an unknown name is reported with its field).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacedBoardSpec {
    /// The face (`+x`, `-x`, `+y`, `-y`, `+z`, `-z`); required on a cuboid, absent for a
    /// planar target.
    #[serde(default)]
    pub face: Option<String>,
    /// Squares along the board's x (columns) and y (rows).
    pub squares: [u32; 2],
    /// Edge of a chessboard square, metres.
    pub square_size_m: f64,
    /// Edge of a marker, metres.
    pub marker_size_m: f64,
    /// OpenCV's name of the marker dictionary, e.g. `DICT_4X4_100`.
    pub dictionary: String,
    /// Id of the board's first marker.
    #[serde(default)]
    pub first_marker_id: u32,
}

impl PlacedBoardSpec {
    /// The entry for `board` on `face`.
    pub fn new(board: &BoardSpec, face: Option<CuboidFace>) -> Self {
        Self {
            face: face.map(|f| f.name().to_string()),
            squares: board.squares,
            square_size_m: board.square_size_m,
            marker_size_m: board.marker_size_m,
            dictionary: board.dictionary.name().to_string(),
            first_marker_id: board.first_marker_id,
        }
    }
}

/// A board file: one planar board, or a cuboid with a board on some faces (centred on it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// The box; absent for a single planar board.
    #[serde(default)]
    pub cuboid: Option<CuboidSpec>,
    /// The boards, in corner-id order.
    pub board: Vec<PlacedBoardSpec>,
}

/// One board of a target, with its place.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetBoard {
    /// The board.
    pub spec: BoardSpec,
    /// Its face on a cuboid; `None` for a planar target.
    pub face: Option<CuboidFace>,
    /// Id of its corner 0 on the target (ids run on over the boards in file order).
    pub first_corner_id: u32,
    /// Target-frame position of the board frame's origin, metres.
    pub origin: DVec3,
    /// Target-frame direction of the board frame's x.
    pub x_axis: DVec3,
    /// Target-frame direction of the board frame's y.
    pub y_axis: DVec3,
    /// Face coordinates (u, v) of the board's top-left corner on its face, metres (zero for a
    /// planar target).
    pub face_offset_m: [f64; 2],
}

impl TargetBoard {
    /// Target-frame position of a board-frame point, metres.
    pub fn to_target(&self, xy: [f64; 2]) -> DVec3 {
        self.origin + self.x_axis * xy[0] + self.y_axis * xy[1]
    }

    /// Target-frame unit normal of the board's plane (x cross y).
    pub fn normal(&self) -> DVec3 {
        self.x_axis.cross(self.y_axis).normalize()
    }
}

/// One corner of the target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetCorner {
    /// Id, unique over the target.
    pub id: u32,
    /// Index of its board in [`Target::boards`].
    pub board: usize,
    /// Position in the target frame, metres.
    pub position: DVec3,
}

/// A calibration target: its boards and every corner's 3D position.
#[derive(Clone, Debug, PartialEq)]
pub struct Target {
    /// Box size (metres) for a cuboid, `None` for a planar board.
    pub cuboid_size_m: Option<DVec3>,
    /// The boards, in corner-id order.
    pub boards: Vec<TargetBoard>,
    /// Every corner, by id (`corners[i].id == i`).
    pub corners: Vec<TargetCorner>,
}

impl Target {
    /// A target of one planar board given by its parts (`source` names where they came from,
    /// for errors, e.g. `flags`).
    pub fn planar(spec: BoardSpec, source: &str) -> Result<Self, BoardError> {
        Self::from_spec(
            &TargetSpec {
                cuboid: None,
                board: vec![PlacedBoardSpec::new(&spec, None)],
            },
            source,
        )
    }

    /// Read a board file.
    pub fn from_file(path: &Path) -> Result<Self, BoardError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| BoardError::Io {
            path: name.clone(),
            source,
        })?;
        Self::parse(&text, &name)
    }

    /// Parse a board file's text (`path` names it in errors).
    pub fn parse(text: &str, path: &str) -> Result<Self, BoardError> {
        let spec: TargetSpec = toml::from_str(text).map_err(|e| BoardError::Parse {
            path: path.to_string(),
            message: e.to_string(),
        })?;
        Self::from_spec(&spec, path)
    }

    /// Check a specification and lay out its corners (`path` names it in errors).
    pub fn from_spec(spec: &TargetSpec, path: &str) -> Result<Self, BoardError> {
        let err = |field: String, message: String| BoardError::Value {
            path: path.to_string(),
            field,
            message,
        };
        if spec.board.is_empty() {
            return Err(err("board".into(), "no board given".into()));
        }
        let size = match &spec.cuboid {
            Some(c) => {
                if c.size_m.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                    return Err(err(
                        "cuboid.size_m".into(),
                        format!("{:?}: every edge must be a positive length", c.size_m),
                    ));
                }
                Some(DVec3::from_array(c.size_m))
            }
            None if spec.board.len() > 1 => {
                return Err(err(
                    "cuboid".into(),
                    format!(
                        "{} boards given but no [cuboid]: more than one board needs a box",
                        spec.board.len()
                    ),
                ));
            }
            None => None,
        };
        let mut boards = Vec::new();
        let mut corners = Vec::new();
        let mut used_faces = Vec::new();
        let mut used_markers: Vec<(Dictionary, u32, u32, usize)> = Vec::new();
        for (i, placed) in spec.board.iter().enumerate() {
            let field = format!("board[{i}].");
            let dictionary = Dictionary::parse(&placed.dictionary).ok_or_else(|| {
                let names: Vec<_> = Dictionary::ALL.iter().map(|d| d.name()).collect();
                err(
                    format!("{field}dictionary"),
                    format!(
                        "unknown {:?}; expected one of {}",
                        placed.dictionary,
                        names.join(", ")
                    ),
                )
            })?;
            let b = &BoardSpec {
                squares: placed.squares,
                square_size_m: placed.square_size_m,
                marker_size_m: placed.marker_size_m,
                dictionary,
                first_marker_id: placed.first_marker_id,
            };
            b.check(path, &field)?;
            let (face, origin, x_axis, y_axis, face_offset_m) = match (size, &placed.face) {
                (None, None) => (None, DVec3::ZERO, DVec3::X, DVec3::Y, [0.0; 2]),
                (None, Some(_)) => {
                    return Err(err(
                        format!("{field}face"),
                        "a face needs a [cuboid]".into(),
                    ));
                }
                (Some(_), None) => {
                    return Err(err(
                        format!("{field}face"),
                        "missing: each board of a cuboid names its face (+x, -x, +y, -y, +z, -z)"
                            .into(),
                    ));
                }
                (Some(size), Some(name)) => {
                    let face = CuboidFace::parse(name).ok_or_else(|| {
                        err(
                            format!("{field}face"),
                            format!("{name:?} is not one of +x, -x, +y, -y, +z, -z"),
                        )
                    })?;
                    if used_faces.contains(&face) {
                        return Err(err(
                            format!("{field}face"),
                            format!("face {name} already has a board"),
                        ));
                    }
                    used_faces.push(face);
                    let frame = face.frame(size);
                    let [w, h] = b.size_m();
                    if w > frame.width_m + 1e-9 || h > frame.height_m + 1e-9 {
                        return Err(err(
                            format!("{field}squares"),
                            format!(
                                "the board ({w} x {h} m) does not fit on face {name} ({} x {} m)",
                                frame.width_m, frame.height_m
                            ),
                        ));
                    }
                    // Centred on the face.
                    let off = [(frame.width_m - w) * 0.5, (frame.height_m - h) * 0.5];
                    (
                        Some(face),
                        frame.point(off[0], off[1]),
                        frame.u_axis,
                        frame.v_axis,
                        off,
                    )
                }
            };
            let (lo, hi) = (b.first_marker_id, b.first_marker_id + b.marker_count());
            if let Some(&(_, olo, ohi, j)) = used_markers
                .iter()
                .find(|(d, olo, ohi, _)| *d == b.dictionary && lo < *ohi && *olo < hi)
            {
                return Err(err(
                    format!("{field}first_marker_id"),
                    format!("markers {lo}..{hi} overlap board[{j}]'s {olo}..{ohi}"),
                ));
            }
            used_markers.push((b.dictionary, lo, hi, i));
            let board = TargetBoard {
                spec: b.clone(),
                face,
                first_corner_id: corners.len() as u32,
                origin,
                x_axis,
                y_axis,
                face_offset_m,
            };
            for local in 0..b.corner_count() {
                // In range by construction of the loop.
                let xy = b.corner_position(local).unwrap_or_default();
                corners.push(TargetCorner {
                    id: corners.len() as u32,
                    board: i,
                    position: board.to_target(xy),
                });
            }
            boards.push(board);
        }
        Ok(Self {
            cuboid_size_m: size,
            boards,
            corners,
        })
    }

    /// The board (index into [`Self::boards`]) and its local corner number of target corner
    /// `id`.
    pub fn locate(&self, id: u32) -> Option<(usize, u32)> {
        let c = self.corners.get(id as usize)?;
        Some((c.board, id - self.boards[c.board].first_corner_id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBOID: &str = r#"
[cuboid]
size_m = [0.6, 0.5, 0.4]

[[board]]
face = "+x"
squares = [5, 4]
square_size_m = 0.1
marker_size_m = 0.075
dictionary = "DICT_4X4_100"
first_marker_id = 0

[[board]]
face = "+z"
squares = [4, 3]
square_size_m = 0.1
marker_size_m = 0.075
dictionary = "DICT_4X4_100"
first_marker_id = 10
"#;

    #[test]
    fn cuboid_corners_have_unique_ids_and_lie_on_their_faces() {
        let t = Target::parse(CUBOID, "cuboid.toml").expect("valid");
        let size = DVec3::new(0.6, 0.5, 0.4);
        assert_eq!(t.corners.len(), 4 * 3 + 3 * 2);
        for (i, c) in t.corners.iter().enumerate() {
            assert_eq!(c.id as usize, i);
            let b = &t.boards[c.board];
            let face = b.face.expect("cuboid");
            let (u, v) = face.frame(size).coords(c.position);
            // On the face plane and inside the board's printed area.
            assert!((c.position - face.frame(size).point(u, v)).length() < 1e-12);
            let [w, h] = b.spec.size_m();
            assert!(u > b.face_offset_m[0] && u < b.face_offset_m[0] + w);
            assert!(v > b.face_offset_m[1] && v < b.face_offset_m[1] + h);
            assert_eq!(t.locate(c.id), Some((c.board, c.id - b.first_corner_id)));
        }
        // The +x board (0.5 x 0.4 m) fills the 0.5 x 0.4 m face: corner 0 is one square in
        // from the left and one down from the top, on x = 0.6.
        let c0 = t.corners[0].position;
        assert!((c0 - DVec3::new(0.6, 0.1, 0.3)).length() < 1e-12, "{c0}");
        // The top board (0.4 x 0.3 m) is centred on the 0.6 x 0.5 m top.
        let b1 = &t.boards[1];
        assert_eq!(b1.first_corner_id, 12);
        assert!(
            (b1.face_offset_m[0] - 0.1).abs() < 1e-12 && (b1.face_offset_m[1] - 0.1).abs() < 1e-12
        );
        assert!(
            t.corners[12..]
                .iter()
                .all(|c| (c.position.z - 0.4).abs() < 1e-12)
        );
    }

    #[test]
    fn planar_board_lies_in_its_plane() {
        let spec = BoardSpec {
            squares: [14, 9],
            square_size_m: 0.04,
            marker_size_m: 0.03,
            dictionary: Dictionary::parse("dict_5x5_250").expect("known"),
            first_marker_id: 0,
        };
        let t = Target::planar(spec, "flags").expect("valid");
        assert_eq!(t.corners.len(), 13 * 8);
        assert!(t.corners.iter().all(|c| c.position.z == 0.0));
        // Corner 0: one square in from the printed top-left; 13 starts the next row down.
        assert!((t.corners[0].position - DVec3::new(0.04, 0.04, 0.0)).length() < 1e-12);
        assert!((t.corners[13].position - DVec3::new(0.04, 0.08, 0.0)).length() < 1e-12);
    }

    #[test]
    fn dictionary_names_round_trip() {
        for d in Dictionary::ALL {
            assert_eq!(Dictionary::parse(d.name()), Some(d));
        }
        assert_eq!(Dictionary::ArucoOriginal.opencv_id(), 16);
        assert_eq!(Dictionary::Dict5x5_250.opencv_id(), 6);
        assert_eq!(Dictionary::Dict7x7_1000.len(), 1000);
        assert_eq!(Dictionary::parse("DICT_9X9_1"), None);
    }

    #[test]
    fn bad_files_name_the_file_and_field() {
        let msg = |text: &str| {
            Target::parse(text, "b.toml")
                .expect_err("refused")
                .to_string()
        };
        let unknown = msg(&CUBOID.replace(
            "DICT_4X4_100\"\nfirst_marker_id = 10",
            "DICT_4X4_7\"\nfirst_marker_id = 10",
        ));
        assert!(
            unknown.starts_with("b.toml:") && unknown.contains("DICT_4X4_7"),
            "{unknown}"
        );
        let face = msg(&CUBOID.replace("\"+z\"", "\"top\""));
        assert!(face.contains("board[1].face"), "{face}");
        let same = msg(&CUBOID.replace("\"+z\"", "\"+x\""));
        assert!(
            same.contains("board[1].face") && same.contains("already"),
            "{same}"
        );
        let overlap = msg(&CUBOID.replace("first_marker_id = 10", "first_marker_id = 5"));
        assert!(overlap.contains("board[1].first_marker_id"), "{overlap}");
        let big = msg(&CUBOID.replace("squares = [5, 4]", "squares = [7, 4]"));
        assert!(
            big.contains("board[0].squares") && big.contains("does not fit"),
            "{big}"
        );
        let marker = msg(&CUBOID.replace(
            "marker_size_m = 0.075\ndictionary = \"DICT_4X4_100\"\nfirst_marker_id = 0",
            "marker_size_m = 0.2\ndictionary = \"DICT_4X4_100\"\nfirst_marker_id = 0",
        ));
        assert!(marker.contains("board[0].marker_size_m"), "{marker}");
        let range = msg(&CUBOID.replace("first_marker_id = 10", "first_marker_id = 95"));
        assert!(
            range.contains("board[1].first_marker_id") && range.contains("DICT_4X4_100"),
            "{range}"
        );
        assert!(msg("[[board]]\nsquares = [5, 5]\n").contains("b.toml"));
        let two = msg(&CUBOID.replace("[cuboid]\nsize_m = [0.6, 0.5, 0.4]\n", ""));
        assert!(two.contains("cuboid"), "{two}");
        assert!(matches!(
            Target::from_file(Path::new("/nonexistent/board.toml")),
            Err(BoardError::Io { .. })
        ));
    }
}
