//! One camera's frame after unprojection: an organised grid of camera-frame points with a
//! per-pixel status, so that every preprocessing step can use pixel neighbourhoods and every
//! removed pixel is counted under the reason it was removed.

use glam::Vec3;

/// Why a pixel is (not) in the cloud. Each preprocessing step only ever moves a pixel from
/// [`Status::Kept`] to its own reason, so the counts say what each step removed.
#[repr(u8)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Status {
    /// Still in the cloud.
    #[default]
    Kept = 0,
    /// The sensor reported no depth (0 mm).
    NoDepth,
    /// The camera model has no ray for this pixel (beyond the metric radius).
    InvalidRay,
    /// Depth at the sensor's saturation value (65535 mm): not a measurement.
    Saturated,
    /// Outside the configured depth range.
    OutOfRange,
    /// Matches the learned background model.
    Background,
    /// Outside the world-space box of interest.
    OutsideBox,
    /// On the floor plane.
    Floor,
    /// A flying pixel at a depth discontinuity.
    Flying,
    /// An isolated outlier (statistical or radius test).
    Outlier,
}

impl Status {
    /// Every status, in discriminant order.
    pub const ALL: [Status; 10] = [
        Status::Kept,
        Status::NoDepth,
        Status::InvalidRay,
        Status::Saturated,
        Status::OutOfRange,
        Status::Background,
        Status::OutsideBox,
        Status::Floor,
        Status::Flying,
        Status::Outlier,
    ];

    /// A short snake_case name (for reports and metrics).
    pub fn name(self) -> &'static str {
        match self {
            Status::Kept => "kept",
            Status::NoDepth => "no_depth",
            Status::InvalidRay => "invalid_ray",
            Status::Saturated => "saturated",
            Status::OutOfRange => "out_of_range",
            Status::Background => "background",
            Status::OutsideBox => "outside_box",
            Status::Floor => "floor",
            Status::Flying => "flying",
            Status::Outlier => "outlier",
        }
    }
}

/// Pixel counts per [`Status`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StatusCounts(pub [usize; Status::ALL.len()]);

impl StatusCounts {
    /// Count of pixels with `status`.
    pub fn get(&self, status: Status) -> usize {
        self.0[status as usize]
    }

    /// Add `other`'s counts.
    pub fn add(&mut self, other: &StatusCounts) {
        for (a, b) in self.0.iter_mut().zip(other.0) {
            *a += b;
        }
    }

    /// Total pixels counted.
    pub fn total(&self) -> usize {
        self.0.iter().sum()
    }
}

/// Something wrong with a whole frame that the fusion worked around, counted and logged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FrameIssue {
    /// The frame's depth image does not have the camera model's size.
    DepthSizeMismatch,
    /// No pixel had a valid depth.
    NoValidDepth,
    /// Every pixel with depth was saturated.
    AllSaturated,
    /// The frame came without colour: points are grey.
    ColorMissing,
    /// The colour image does not have the colour camera's size: points are grey.
    ColorSizeMismatch,
    /// Nearly every valid pixel was a flying pixel: the frame is noise.
    MostlyFlying,
}

impl FrameIssue {
    /// What happened, for logs.
    pub fn describe(self) -> &'static str {
        match self {
            FrameIssue::DepthSizeMismatch => "depth image size differs from the camera model",
            FrameIssue::NoValidDepth => "no pixel has a valid depth",
            FrameIssue::AllSaturated => "every depth pixel is saturated",
            FrameIssue::ColorMissing => "no colour image: points left grey",
            FrameIssue::ColorSizeMismatch => {
                "colour image size differs from the colour camera: points left grey"
            }
            FrameIssue::MostlyFlying => "nearly every valid pixel is a flying pixel",
        }
    }
}

/// One camera's organised frame, reused from capture to capture.
#[derive(Clone, Debug, Default)]
pub struct CameraFrame {
    /// Index of the camera in the rig.
    pub camera: usize,
    /// Grid width in pixels (the depth image's).
    pub width: usize,
    /// Grid height in pixels.
    pub height: usize,
    /// Camera-frame points, metres, row-major; meaningful where `status` is [`Status::Kept`].
    pub points: Vec<Vec3>,
    /// Per-pixel status.
    pub status: Vec<Status>,
    /// sRGB colour per pixel, meaningful where kept (grey where unknown).
    pub colors: Vec<[u8; 3]>,
    /// Camera-frame unit normals facing the camera, meaningful where kept (zero where
    /// unknown).
    pub normals: Vec<Vec3>,
    /// Frame-level problems met while processing this frame.
    pub issues: Vec<FrameIssue>,
}

/// A frame's points and statuses, read-only: what the steps that write the colours and the
/// normals both read, so that they can run at once (see [`CameraFrame::parts`]).
#[derive(Clone, Copy, Debug)]
pub struct Geometry<'a> {
    /// Grid width, pixels.
    pub width: usize,
    /// Grid height, pixels.
    pub height: usize,
    /// Camera-frame points, metres, row-major.
    pub points: &'a [Vec3],
    /// Per-pixel status.
    pub status: &'a [Status],
}

impl Geometry<'_> {
    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.status.len()
    }

    /// True when the grid has no pixel.
    pub fn is_empty(&self) -> bool {
        self.status.is_empty()
    }
}

/// A frame split into its read-only geometry and its written buffers.
#[derive(Debug)]
pub struct FrameParts<'a> {
    /// Points and statuses.
    pub geometry: Geometry<'a>,
    /// sRGB colour per pixel.
    pub colors: &'a mut Vec<[u8; 3]>,
    /// Unit normal per pixel.
    pub normals: &'a mut Vec<Vec3>,
    /// Frame-level issues.
    pub issues: &'a mut Vec<FrameIssue>,
}

/// Record a frame-level issue once.
pub(crate) fn note(issues: &mut Vec<FrameIssue>, issue: FrameIssue) {
    if !issues.contains(&issue) {
        issues.push(issue);
    }
}

impl CameraFrame {
    /// The frame split into its geometry and its colour, normal and issue buffers.
    pub fn parts(&mut self) -> FrameParts<'_> {
        FrameParts {
            geometry: Geometry {
                width: self.width,
                height: self.height,
                points: &self.points,
                status: &self.status,
            },
            colors: &mut self.colors,
            normals: &mut self.normals,
            issues: &mut self.issues,
        }
    }

    /// [`Self::reset`] for a caller that writes every pixel's status itself: the statuses
    /// are left as they were (only resized), sparing a pass over the grid each frame.
    pub(crate) fn reset_for_overwrite(&mut self, camera: usize, width: usize, height: usize) {
        let n = width * height;
        self.camera = camera;
        self.width = width;
        self.height = height;
        self.points.resize(n, Vec3::ZERO);
        self.status.resize(n, Status::NoDepth);
        self.colors.resize(n, GREY);
        self.normals.resize(n, Vec3::ZERO);
        self.issues.clear();
    }

    /// Size the grid to `width` x `height` and mark every pixel [`Status::NoDepth`]
    /// (allocates only when growing). Points, colours and normals keep stale values: they are
    /// meaningful only where a step has kept the pixel and written them (clearing 28 bytes a
    /// pixel for eight cameras every frame would cost more than the unprojection).
    pub fn reset(&mut self, camera: usize, width: usize, height: usize) {
        self.reset_for_overwrite(camera, width, height);
        self.status.fill(Status::NoDepth);
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.status.len()
    }

    /// True when the grid has no pixel.
    pub fn is_empty(&self) -> bool {
        self.status.is_empty()
    }

    /// Pixel counts per status.
    pub fn counts(&self) -> StatusCounts {
        // Most of a frame is long runs of one status (empty, far, background): a block of
        // 64 that is all one status (a fold with no early exit, which compiles to vector
        // instructions) is counted at once. The others go through four histograms,
        // merged at the end: one counter per element would make every increment wait on the
        // last (the grid is 368k pixels, counted every frame).
        const BLOCK: usize = 64;
        let mut h = [[0usize; Status::ALL.len()]; 4];
        let mixed = |c: &[Status], h: &mut [[usize; Status::ALL.len()]; 4]| {
            let mut quads = c.chunks_exact(4);
            for q in &mut quads {
                h[0][q[0] as usize] += 1;
                h[1][q[1] as usize] += 1;
                h[2][q[2] as usize] += 1;
                h[3][q[3] as usize] += 1;
            }
            for s in quads.remainder() {
                h[0][*s as usize] += 1;
            }
        };
        let mut blocks = self.status.chunks_exact(BLOCK);
        for b in &mut blocks {
            match <&[Status; BLOCK]>::try_from(b) {
                Ok(a) if a.iter().fold(true, |same, s| same & (*s == a[0])) => {
                    h[0][a[0] as usize] += BLOCK
                }
                _ => mixed(b, &mut h),
            }
        }
        mixed(blocks.remainder(), &mut h);
        let mut c = StatusCounts::default();
        for (k, v) in c.0.iter_mut().enumerate() {
            *v = h.iter().map(|x| x[k]).sum();
        }
        c
    }

    /// Record a frame-level issue once.
    pub fn note(&mut self, issue: FrameIssue) {
        note(&mut self.issues, issue);
    }
}

/// Statuses per block of [`any_kept`]'s fast test.
pub(crate) const KEPT_BLOCK: usize = 32;

/// True when `statuses` holds a [`Status::Kept`]. Whole blocks of [`KEPT_BLOCK`] are tested as
/// arrays of a known length by a fold with no early exit, which unrolls into a few vector
/// instructions (a search of a slice stays a loop of one status a step; these searches run
/// over every pixel of every frame, most of them empty).
#[inline]
pub(crate) fn any_kept(statuses: &[Status]) -> bool {
    let mut blocks = statuses.chunks_exact(KEPT_BLOCK);
    let whole = blocks.any(|b| match <&[Status; KEPT_BLOCK]>::try_from(b) {
        Ok(a) => a.iter().fold(false, |any, s| any | (*s == Status::Kept)),
        Err(_) => b.contains(&Status::Kept),
    });
    whole || blocks.remainder().contains(&Status::Kept)
}

/// The first and last kept pixel of a row of statuses. Searched by blocks whose test has no
/// early exit, so that it compiles to a few vector instructions a block (the flying-pixel,
/// outlier, normals and regularisation steps search every row of every frame, most of it
/// empty: a plain search costs several instructions a pixel).
pub(crate) fn kept_span(row: &[Status]) -> Option<(usize, usize)> {
    let blocks = row.len().div_ceil(KEPT_BLOCK);
    let block = |k: usize| &row[k * KEPT_BLOCK..((k + 1) * KEPT_BLOCK).min(row.len())];
    let first_block = (0..blocks).find(|&k| any_kept(block(k)))?;
    let last_block = (first_block..blocks).rev().find(|&k| any_kept(block(k)))?;
    let first = block(first_block).iter().position(|s| *s == Status::Kept)?;
    let last = block(last_block).iter().rposition(|s| *s == Status::Kept)?;
    Some((
        first_block * KEPT_BLOCK + first,
        last_block * KEPT_BLOCK + last,
    ))
}

/// Row and column of grid indices by a multiply instead of two integer divisions (these run
/// per kept pixel in several steps; a 64-bit division costs tens of cycles).
#[derive(Clone, Copy, Debug)]
pub struct GridIndex {
    width: usize,
    inv_width: f64,
}

impl GridIndex {
    /// For a grid `width` pixels wide (at least 1).
    pub fn new(width: usize) -> Self {
        let width = width.max(1);
        Self {
            width,
            inv_width: 1.0 / width as f64,
        }
    }

    /// (u, v) = (column, row) of index `i`. Exact for grids of fewer than 2^40 pixels: the
    /// half-pixel offset keeps the product away from integer boundaries.
    #[inline]
    pub fn uv(&self, i: usize) -> (usize, usize) {
        let v = ((i as f64 + 0.5) * self.inv_width) as usize;
        (i - v * self.width, v)
    }
}

/// Colour given to points whose colour is unknown.
pub const GREY: [u8; 3] = [128, 128, 128];

/// A seeded xorshift32 sequence, for the tests' random grids (the same numbers every run).
#[cfg(test)]
pub(crate) fn xorshift(seed: u32) -> impl FnMut() -> u32 {
    let mut x = seed;
    move || {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_index_matches_division() {
        for w in [1usize, 7, 320, 640, 1024, 4096] {
            let g = GridIndex::new(w);
            for i in (0..w * 3000).step_by(w / 7 + 1).chain([w * 3000 - 1]) {
                assert_eq!(g.uv(i), (i % w, i / w), "w {w} i {i}");
            }
        }
    }

    #[test]
    fn counts_cover_every_pixel() {
        let mut f = CameraFrame::default();
        f.reset(0, 7, 3);
        f.status[4] = Status::Kept;
        f.status[20] = Status::Floor;
        let c = f.counts();
        assert_eq!(c.total(), 21);
        assert_eq!((c.get(Status::Kept), c.get(Status::Floor)), (1, 1));
        assert_eq!(c.get(Status::NoDepth), 19);
    }

    #[test]
    fn kept_span_finds_the_first_and_last_kept_pixel() {
        let plain = |row: &[Status]| {
            let first = row.iter().position(|s| *s == Status::Kept)?;
            let last = row.iter().rposition(|s| *s == Status::Kept)?;
            Some((first, last))
        };
        let mut rnd = xorshift(0x9e37_79b9);
        for len in [0usize, 1, 5, 31, 32, 33, 64, 100, 640] {
            for density in [0, 1, 3, 50] {
                let row: Vec<Status> = (0..len)
                    .map(|_| {
                        let x = rnd();
                        if x % 100 < density {
                            Status::Kept
                        } else {
                            Status::ALL[1 + x as usize % (Status::ALL.len() - 1)]
                        }
                    })
                    .collect();
                assert_eq!(kept_span(&row), plain(&row), "{len} {density}");
                // A lone kept pixel at each end of a block.
                for at in [0, len / 2, len.saturating_sub(1)] {
                    let mut lone = vec![Status::Background; len];
                    if len > 0 {
                        lone[at] = Status::Kept;
                        assert_eq!(kept_span(&lone), Some((at, at)));
                    }
                }
            }
        }
    }
    #[test]
    fn any_kept_agrees_with_a_plain_search() {
        for len in [0usize, 1, 31, 32, 33, 64, 65, 200] {
            let mut row = vec![Status::Background; len];
            assert!(!any_kept(&row));
            for at in 0..len {
                row[at] = Status::Kept;
                assert!(any_kept(&row), "{len} {at}");
                assert!(!any_kept(&row[..at]) && any_kept(&row[at..]));
                row[at] = Status::Flying;
            }
        }
    }

    #[test]
    fn counts_match_a_plain_count_on_runs_of_one_status() {
        // Runs of every length around the 64-pixel block, each of one status.
        let mut f = CameraFrame::default();
        f.reset(0, 997, 5);
        let mut k = 0;
        let mut run = 1;
        while k < f.status.len() {
            let end = (k + run).min(f.status.len());
            f.status[k..end].fill(Status::ALL[run % Status::ALL.len()]);
            k = end;
            run = run * 3 % 200 + 1;
        }
        let c = f.counts();
        for s in Status::ALL {
            let plain = f.status.iter().filter(|&&t| t == s).count();
            assert_eq!(c.get(s), plain, "{s:?}");
        }
        assert_eq!(c.total(), f.status.len());
    }

    #[test]
    fn counts_match_a_plain_count_on_a_mixed_grid() {
        // Every status, from a seeded sequence, on a grid whose size is not a multiple of 4.
        let mut f = CameraFrame::default();
        f.reset(0, 641, 67);
        let mut rnd = xorshift(0x2545_f491);
        for s in &mut f.status {
            *s = Status::ALL[rnd() as usize % Status::ALL.len()];
        }
        let c = f.counts();
        for s in Status::ALL {
            let plain = f.status.iter().filter(|&&t| t == s).count();
            assert_eq!(c.get(s), plain, "{s:?}");
        }
        assert_eq!(c.total(), f.len());
    }
}
