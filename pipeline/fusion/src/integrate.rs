//! Integration: every camera's kept points into the world frame, overlapping cameras' points
//! merged on a voxel hash grid (mean position and colour, summed normal) under a point budget.

use crate::frame::{CameraFrame, Status};
use crate::unproject::CameraModel;
use glam::Vec3;
use holorig_core::cloud::PointCloud;
use rayon::prelude::*;

/// Camera index given to points whose camera is unknown.
pub const NO_CAMERA: u8 = u8::MAX;

/// A cloud in the world frame with, per point, the camera that captured it (normals are
/// oriented toward it).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WorldCloud {
    /// Points (world frame, metres), colours and unit normals (zero where unknown; never in
    /// [`crate::Fusion`]'s output, see [`fill_missing_normals`]).
    pub cloud: PointCloud,
    /// Camera index per point ([`NO_CAMERA`] where unknown).
    pub cameras: Vec<u8>,
}

impl WorldCloud {
    /// Remove every point, keeping the buffers.
    pub fn clear(&mut self) {
        self.cloud.clear();
        self.cameras.clear();
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    /// True when the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// Append one point.
    #[inline]
    pub fn push(&mut self, position: Vec3, color: [u8; 3], normal: Vec3, camera: u8) {
        self.cloud.push(position, color, normal);
        self.cameras.push(camera);
    }
}

fn camera_id(camera: usize) -> u8 {
    u8::try_from(camera).unwrap_or(NO_CAMERA)
}

/// `n`, or zero when not finite: a NaN normal summed into a voxel would spoil its others'.
#[inline]
fn finite_or_zero(n: Vec3) -> Vec3 {
    if n.is_finite() { n } else { Vec3::ZERO }
}

/// What [`fill_missing_normals`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NormalFill {
    /// Points given the unit vector toward their camera's centre as normal.
    pub viewing_ray: usize,
    /// Points dropped for want of that ray (unknown camera, non-finite position, or a point
    /// at the camera's centre).
    pub dropped: usize,
}

/// Make every normal of `cloud` finite and unit: a point whose normal is zero or not finite
/// (none could be estimated, or its voxel's normals cancelled in the merge) gets the unit
/// vector from it to its camera's centre (`centres[camera]`, the cloud's frame); one without
/// that ray is dropped. The order of the others is kept; allocates nothing.
pub fn fill_missing_normals(cloud: &mut WorldCloud, centres: &[Vec3]) -> NormalFill {
    let mut fill = NormalFill::default();
    let c = &mut cloud.cloud;
    let n = cloud
        .cameras
        .len()
        .min(c.positions.len())
        .min(c.colors.len())
        .min(c.normals.len());
    // Write index: equal to the read index until the first drop.
    let mut w = 0;
    for i in 0..n {
        let normal = c.normals[i];
        let l2 = normal.length_squared();
        // Nearly every normal is already unit (the merge normalised it); NaN fails this.
        let unit = if (l2 - 1.0).abs() <= 1e-4 {
            Some(normal)
        } else if let Some(u) = normal.try_normalize() {
            Some(u)
        } else {
            let ray = centres
                .get(cloud.cameras[i] as usize)
                .and_then(|o| (*o - c.positions[i]).try_normalize());
            fill.viewing_ray += ray.is_some() as usize;
            ray
        };
        let Some(unit) = unit else {
            fill.dropped += 1;
            continue;
        };
        c.normals[w] = unit;
        if w != i {
            c.positions[w] = c.positions[i];
            c.colors[w] = c.colors[i];
            cloud.cameras[w] = cloud.cameras[i];
        }
        w += 1;
    }
    c.positions.truncate(w);
    c.colors.truncate(w);
    c.normals.truncate(w);
    cloud.cameras.truncate(w);
    fill
}

#[derive(Clone, Copy, Debug, Default)]
struct Cell {
    key: u64,
    position: Vec3,
    normal: Vec3,
    color: [u32; 3],
    /// Points summed (bits 8 and up; a set holds far fewer than 2^24) and the camera of the
    /// first (bits 0-7), in one word: a cell is then 48 bytes, not 56.
    count_camera: u32,
}

const EMPTY: u32 = u32::MAX;

impl Cell {
    #[inline]
    fn add(&mut self, position: Vec3, normal: Vec3, color: [u8; 3]) {
        self.position += position;
        self.normal += normal;
        for (a, b) in self.color.iter_mut().zip(color) {
            *a += b as u32;
        }
        self.count_camera += 1 << 8;
    }

    /// Points summed.
    #[inline]
    fn count(&self) -> u32 {
        self.count_camera >> 8
    }

    #[inline]
    fn add_run(&mut self, run: &Run) {
        self.position += run.position;
        self.normal += run.normal;
        for (a, b) in self.color.iter_mut().zip(run.color) {
            *a += b as u32;
        }
        self.count_camera += (run.count as u32) << 8;
    }
}

/// A run of consecutive points of one camera in one voxel, summed: what [`Bucketed`] stores
/// and the merge reads, in 40 bytes (a set makes about 230,000, and moving them through
/// memory is much of the merge's cost).
#[derive(Clone, Copy, Debug, Default)]
struct Run {
    key: u64,
    position: Vec3,
    normal: Vec3,
    /// Colour sums: at most [`Run::MAX_POINTS`] x 255, within a u16.
    color: [u16; 3],
    count: u8,
    camera: u8,
}

impl Run {
    /// Most points a run sums (a longer run of one voxel starts another).
    const MAX_POINTS: u8 = u8::MAX;

    #[inline]
    fn add(&mut self, position: Vec3, normal: Vec3, color: [u8; 3]) {
        self.position += position;
        self.normal += normal;
        for (a, b) in self.color.iter_mut().zip(color) {
            *a += b as u16;
        }
        self.count += 1;
    }

    /// The run as a merge cell (keyed `key`).
    #[inline]
    fn cell(&self, key: u64) -> Cell {
        Cell {
            key,
            position: self.position,
            normal: self.normal,
            color: self.color.map(u32::from),
            count_camera: (self.count as u32) << 8 | self.camera as u32,
        }
    }
}

/// One share of the voxels (those whose block hashes to it), merged by one thread.
#[derive(Clone, Debug, Default)]
struct Part {
    slots: Vec<u32>,
    cells: Vec<Cell>,
}

/// Voxel merging into reused buffers: an open-addressing hash of voxel keys, one pass, no
/// sort; the voxels are split by block hash into one share per thread, merged in parallel.
#[derive(Default)]
pub struct VoxelMerger {
    /// Never shrunk (a budget's coarser pass uses fewer shares than the first): parts dropped
    /// and made again would allocate every set.
    parts: Vec<Part>,
    /// How many of `parts` the last merge used.
    active: usize,
}

/// What a budgeted merge did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MergeReport {
    /// Points going in.
    pub points_in: usize,
    /// Points coming out.
    pub points_out: usize,
    /// Voxel edge finally used, metres.
    pub voxel_m: f32,
    /// Merge passes run (more than one when the budget forced a coarser voxel).
    pub passes: u32,
    /// Points dropped by even decimation after the last pass (0 unless the budget was still
    /// exceeded).
    pub decimated: usize,
}

#[inline]
fn voxel_key(p: Vec3, inv: f32) -> Option<u64> {
    // 21 bits per axis around the origin: +-1 M voxels, plenty at millimetre voxels. Biased
    // to be positive, so that truncation is the floor (the library floor is a software call
    // on baseline x86_64).
    const HALF: f32 = (1u32 << 20) as f32;
    let q = p * inv + Vec3::splat(HALF);
    // Written so that NaN fails the test.
    if !(q.cmpge(Vec3::ZERO).all() && q.cmplt(Vec3::splat(2.0 * HALF)).all()) {
        return None;
    }
    let (x, y, z) = (q.x as u32 as u64, q.y as u32 as u64, q.z as u32 as u64);
    Some(x << 42 | y << 21 | z)
}

/// Home slot of a voxel key in a table of `1 << (run_bits + 9)` slots. Voxels of one 8x8x8
/// block share a 512-slot run of the table, so that consecutive pixels of a scan (neighbours in
/// space) touch the same cache lines; the blocks are spread over the runs by the top bits of a
/// multiplicative (Fibonacci) hash, and within a run their voxels' places are permuted by its
/// low bits: blocks sharing a run would otherwise put a surface's voxels (the same pattern of
/// low coordinates, block after block along a flat surface) on the same slots, and probe long.
#[inline]
fn home_slot(key: u64, run_bits: u32) -> u64 {
    const LOW: u64 = 0b111 | 0b111 << 21 | 0b111 << 42;
    let block = key & !LOW;
    let local = (key & 0b111) | (key >> 21 & 0b111) << 3 | (key >> 42 & 0b111) << 6;
    let h = block.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    (h >> (64 - run_bits)) << 9 | (local ^ (h >> 23 & 0x1FF))
}

/// One camera's points sorted into the merge's shares ahead of the merge, in the parallel
/// per-camera phase, for one voxel size: per share, runs of consecutive points in one voxel
/// already summed (neighbouring pixels of a row often share a voxel). The merge then reads
/// these partial sums in order instead of every point's fields at random, and no world-frame
/// copy of the points is made. (Summing all of a camera's points per voxel with a hash here
/// was measured slower overall: a camera puts only 1.3 points in a 5 mm voxel.)
#[derive(Clone, Debug, Default)]
pub struct Bucketed {
    shares: Vec<Vec<Run>>,
    voxel_m: f32,
    inv: f32,
    /// Points added since the last [`Self::begin`] (with a finite voxel or not).
    points: usize,
    camera: u8,
}

impl Bucketed {
    /// Forget the points.
    pub fn clear(&mut self) {
        self.shares.iter_mut().for_each(Vec::clear);
        self.points = 0;
    }

    /// Start collecting camera `camera`'s points for voxels of `voxel_m` metres, to be split
    /// into `shares` shares.
    pub fn begin(&mut self, camera: usize, voxel_m: f32, shares: usize) {
        let shares = shares.clamp(1, MAX_SHARES);
        self.shares.resize_with(shares, Vec::new);
        self.shares.iter_mut().for_each(Vec::clear);
        self.voxel_m = voxel_m;
        self.inv = 1.0 / voxel_m.max(1e-6);
        self.points = 0;
        self.camera = camera_id(camera);
    }

    /// Add one point (world frame, metres; unit normal; colour). Points with no finite voxel
    /// are counted and dropped; a non-finite normal counts as none (zero).
    #[inline]
    pub fn add(&mut self, position: Vec3, normal: Vec3, color: [u8; 3]) {
        self.points += 1;
        let Some(key) = voxel_key(position, self.inv) else {
            return;
        };
        let normal = finite_or_zero(normal);
        let j = share_of(key, self.shares.len() as u64) as usize;
        let share = &mut self.shares[j];
        match share.last_mut() {
            Some(last) if last.key == key && last.count < Run::MAX_POINTS => {
                last.add(position, normal, color)
            }
            _ => share.push(Run {
                key,
                position,
                normal,
                color: color.map(u16::from),
                count: 1,
                camera: self.camera,
            }),
        }
    }

    /// Collect camera `frame.camera`'s kept pixels among `pixels` and the camera-frame points
    /// `extra` (positions, colours, normals), moved into the world frame by `model`.
    pub fn build_camera(
        &mut self,
        model: &CameraModel,
        frame: &CameraFrame,
        pixels: &[u32],
        extra: (&[Vec3], &[[u8; 3]], &[Vec3]),
        voxel_m: f32,
        shares: usize,
    ) {
        let (positions, colors, normals) = extra;
        self.begin(frame.camera, voxel_m, shares);
        self.make_room(pixels.len() + positions.len());
        for &i in pixels {
            let i = i as usize;
            if frame.status.get(i) == Some(&Status::Kept) {
                let (p, c, n) = (frame.points[i], frame.colors[i], frame.normals[i]);
                self.add(model.to_world(p), model.rotate_to_world(n), c);
            }
        }
        for ((p, c), n) in positions.iter().zip(colors).zip(normals) {
            self.add(model.to_world(*p), model.rotate_to_world(*n), *c);
        }
    }

    /// All of `cloud`'s points, as one camera's (the first point's camera is each voxel's).
    pub fn build(&mut self, cloud: &WorldCloud, voxel_m: f32, shares: usize) {
        self.begin(0, voxel_m, shares);
        self.make_room(cloud.len());
        let c = &cloud.cloud;
        for (i, p) in c.positions.iter().enumerate() {
            self.camera = cloud.cameras[i];
            self.add(*p, c.normals[i], c.colors[i]);
        }
    }

    /// Room in every share for twice its even part of `points` (the block hash spreads them
    /// within a few percent of even): a share growing during a set would allocate on the hot
    /// path. A no-op once the room is there.
    fn make_room(&mut self, points: usize) {
        let even = points.div_ceil(self.shares.len().max(1));
        for share in &mut self.shares {
            share.reserve(2 * even);
        }
    }

    /// Points that went in.
    pub fn points(&self) -> usize {
        self.points
    }

    /// Partial sums they make (runs of consecutive points in one voxel).
    pub fn voxels(&self) -> usize {
        self.shares.iter().map(Vec::len).sum()
    }
}

/// Most shares a merge splits into.
const MAX_SHARES: usize = 64;

/// Shares per thread of the pool: enough that one share's hash table (the standard rig's
/// 140,000 voxels over 16 shares) stays within a core's L2 cache while it is filled at random.
pub const SHARES_PER_THREAD: usize = 8;

/// The share of a voxel: its 8x8x8 block mixed by a 64-bit finaliser (the table's
/// multiplicative hash leaves the middle bits depending on few of the block's: one share got
/// twice the other's voxels), mapped onto `shares` by a multiply rather than a modulo.
#[inline]
fn share_of(key: u64, shares: u64) -> u64 {
    const LOW: u64 = 0b111 | 0b111 << 21 | 0b111 << 42;
    let mut h = key & !LOW;
    h ^= h >> 33;
    h = h.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    h ^= h >> 33;
    h = h.wrapping_mul(0xC4CE_B9FE_1A85_EC53);
    h ^= h >> 33;
    ((h >> 32) * shares) >> 32
}

impl Part {
    fn reset(&mut self, points: usize, parts: usize) -> (u64, u32) {
        self.cells.clear();
        // Room for a cell per input (the most there can be), so that filling never grows it.
        self.cells.reserve(points / parts.max(1));
        let size = (2 * points / parts).next_power_of_two().max(1024);
        self.slots.clear();
        self.slots.resize(size, EMPTY);
        ((size - 1) as u64, size.trailing_zeros() - 9)
    }

    /// The index of voxel `key`'s cell, made from `new` when the voxel is not there yet.
    #[inline]
    fn cell(
        &mut self,
        key: u64,
        slot: u64,
        mask: u64,
        new: impl FnOnce() -> Cell,
    ) -> (usize, bool) {
        let mut slot = slot;
        loop {
            let s = self.slots[slot as usize];
            if s == EMPTY {
                self.slots[slot as usize] = self.cells.len() as u32;
                self.cells.push(new());
                return (self.cells.len() - 1, true);
            }
            if self.cells[s as usize].key == key {
                return (s as usize, false);
            }
            slot = (slot + 1) & mask;
        }
    }

    /// Add point `i` of `input` (voxel `key`) to its cell.
    #[inline]
    fn insert(&mut self, key: u64, slot: u64, mask: u64, input: &WorldCloud, i: usize) {
        let (cell, _) = self.cell(key, slot, mask, || Cell {
            key,
            count_camera: input.cameras[i] as u32,
            ..Cell::default()
        });
        let c = &input.cloud;
        self.cells[cell].add(c.positions[i], finite_or_zero(c.normals[i]), c.colors[i]);
    }

    /// Accumulate the points of `inputs` whose voxel falls in share `part` of `parts`.
    fn accumulate(&mut self, inputs: &[&WorldCloud], inv: f32, part: u64, parts: u64) {
        let n: usize = inputs.iter().map(|c| c.len()).sum();
        let (mask, run_bits) = self.reset(n, parts as usize);
        for input in inputs {
            for (i, p) in input.cloud.positions.iter().enumerate() {
                let Some(key) = voxel_key(*p, inv) else {
                    continue;
                };
                if share_of(key, parts) != part {
                    continue;
                }
                let slot = home_slot(key, run_bits);
                self.insert(key, slot, mask, input, i);
            }
        }
    }

    /// Accumulate share `part` of `parts` of the buckets' voxels: their own share when they
    /// were built for this voxel size (`coarse` is `None`), else every voxel re-keyed by its
    /// mean position on the coarser grid of `1 / coarse` metres.
    fn accumulate_cells(
        &mut self,
        buckets: &[&Bucketed],
        coarse: Option<f32>,
        part: usize,
        parts: usize,
    ) {
        let n = match coarse {
            None => buckets
                .iter()
                .filter_map(|b| b.shares.get(part))
                .map(Vec::len)
                .sum(),
            Some(_) => buckets.iter().map(|b| b.voxels()).sum::<usize>() / parts.max(1),
        };
        let (mask, run_bits) = self.reset(n, 1);
        for b in buckets {
            match coarse {
                None => {
                    for run in b.shares.get(part).into_iter().flatten() {
                        let slot = home_slot(run.key, run_bits);
                        let (cell, new) = self.cell(run.key, slot, mask, || run.cell(run.key));
                        if !new {
                            self.cells[cell].add_run(run);
                        }
                    }
                }
                Some(inv) => {
                    for run in b.shares.iter().flatten() {
                        let mean = run.position / run.count.max(1) as f32;
                        let Some(key) = voxel_key(mean, inv) else {
                            continue;
                        };
                        if share_of(key, parts as u64) != part as u64 {
                            continue;
                        }
                        let slot = home_slot(key, run_bits);
                        let (cell, new) = self.cell(key, slot, mask, || run.cell(key));
                        if !new {
                            self.cells[cell].add_run(run);
                        }
                    }
                }
            }
        }
    }

    /// Write the merged points of this share into `out` (slices of its length).
    fn emit(
        &self,
        positions: &mut [Vec3],
        colors: &mut [[u8; 3]],
        normals: &mut [Vec3],
        cameras: &mut [u8],
    ) {
        for ((((cell, p), c), n), cam) in self
            .cells
            .iter()
            .zip(positions)
            .zip(colors)
            .zip(normals)
            .zip(cameras)
        {
            let k = cell.count();
            // The count is at least 1 for every cell; the reciprocal spares three divisions.
            let r = 1.0 / k as f32;
            *p = cell.position * r;
            *c = cell.color.map(|v| (v as f32 * r + 0.5) as u8);
            // A sum cancelled to rounding noise (a thin sheet seen from both sides) has no
            // direction: zero, which `fill_missing_normals` mends.
            let n2 = cell.normal.length_squared();
            let floor = 1e-3 * k as f32;
            *n = if n2 > floor * floor {
                cell.normal * n2.sqrt().recip()
            } else {
                Vec3::ZERO
            };
            *cam = cell.count_camera as u8;
        }
    }
}

/// Each share writes its own run of the output, in parallel (by halves, through `join`: no
/// allocation).
fn emit_shares(
    parts: &[Part],
    positions: &mut [Vec3],
    colors: &mut [[u8; 3]],
    normals: &mut [Vec3],
    cameras: &mut [u8],
) {
    match parts {
        [] => {}
        [one] => one.emit(positions, colors, normals, cameras),
        _ => {
            let (left, right) = parts.split_at(parts.len() / 2);
            let m: usize = left.iter().map(|p| p.cells.len()).sum();
            let (p0, p1) = positions.split_at_mut(m);
            let (c0, c1) = colors.split_at_mut(m);
            let (n0, n1) = normals.split_at_mut(m);
            let (a0, a1) = cameras.split_at_mut(m);
            rayon::join(
                || emit_shares(left, p0, c0, n0, a0),
                || emit_shares(right, p1, c1, n1, a1),
            );
        }
    }
}

impl VoxelMerger {
    /// Merge `input` on a grid of `voxel_m` cubes, writing `out`: per occupied voxel the mean
    /// position and colour, the normalised sum of normals (zero where they cancel or none is
    /// known: [`fill_missing_normals`] mends those) and the camera of its first point.
    /// Points with non-finite positions are dropped, non-finite normals ignored. A voxel sums at most 2^24 points (a
    /// whole rig's capture set is under 2^22). Runs on the current rayon pool.
    pub fn merge(&mut self, input: &WorldCloud, voxel_m: f32, out: &mut WorldCloud) {
        self.merge_all(&[input], voxel_m, out);
    }

    /// [`Self::merge`] of the union of several clouds (one per camera, say).
    pub fn merge_all(&mut self, inputs: &[&WorldCloud], voxel_m: f32, out: &mut WorldCloud) {
        let parts = rayon::current_num_threads().clamp(1, MAX_SHARES);
        self.use_parts(parts);
        let inv = 1.0 / voxel_m.max(1e-6);
        self.parts[..parts]
            .par_iter_mut()
            .enumerate()
            .for_each(|(j, part)| part.accumulate(inputs, inv, j as u64, parts as u64));
        self.emit(out);
    }

    /// Merge cameras' pre-merged voxels ([`Bucketed`], all built for one voxel size and
    /// share count) into `out`; with `coarser_m`, on that coarser grid instead (each voxel
    /// moved by its mean position).
    pub fn merge_buckets(
        &mut self,
        buckets: &[&Bucketed],
        coarser_m: Option<f32>,
        out: &mut WorldCloud,
    ) {
        let built = buckets.iter().map(|b| b.shares.len()).max().unwrap_or(1);
        let parts = match coarser_m {
            None => built,
            Some(_) => rayon::current_num_threads(),
        }
        .clamp(1, MAX_SHARES);
        let coarse = coarser_m.map(|v| 1.0 / v.max(1e-6));
        self.use_parts(parts);
        self.parts[..parts]
            .par_iter_mut()
            .enumerate()
            .for_each(|(j, part)| part.accumulate_cells(buckets, coarse, j, parts));
        self.emit(out);
    }

    /// Make at least `parts` parts and use the first `parts`.
    fn use_parts(&mut self, parts: usize) {
        if self.parts.len() < parts {
            self.parts.resize_with(parts, Part::default);
        }
        self.active = parts;
    }

    fn emit(&mut self, out: &mut WorldCloud) {
        let parts = &self.parts[..self.active.min(self.parts.len())];
        let total: usize = parts.iter().map(|p| p.cells.len()).sum();
        let c = &mut out.cloud;
        c.positions.resize(total, Vec3::ZERO);
        c.colors.resize(total, [0; 3]);
        c.normals.resize(total, Vec3::ZERO);
        out.cameras.resize(total, NO_CAMERA);
        emit_shares(
            parts,
            &mut c.positions,
            &mut c.colors,
            &mut c.normals,
            &mut out.cameras,
        );
    }

    /// Merge with `voxel_m`, and coarser voxels while the result exceeds `budget` points (the
    /// count of a surface's voxels scales with the inverse square of their edge), then
    /// decimate evenly if still over.
    pub fn merge_within_budget(
        &mut self,
        inputs: &[&WorldCloud],
        voxel_m: f32,
        budget: usize,
        out: &mut WorldCloud,
    ) -> MergeReport {
        let points_in = inputs.iter().map(|c| c.len()).sum();
        self.coarsen_to_budget(voxel_m, budget, points_in, out, |m, voxel, _, out| {
            m.merge_all(inputs, voxel, out)
        })
    }

    /// [`Self::merge_within_budget`] of cameras' pre-merged voxels, built for one voxel size:
    /// the coarser passes re-merge those voxels (by their mean positions) rather than points.
    pub fn merge_buckets_within_budget(
        &mut self,
        buckets: &[&Bucketed],
        budget: usize,
        out: &mut WorldCloud,
    ) -> MergeReport {
        let voxel_m = buckets.iter().map(|b| b.voxel_m).fold(0.0, f32::max);
        let points_in = buckets.iter().map(|b| b.points).sum();
        self.coarsen_to_budget(voxel_m, budget, points_in, out, |m, voxel, pass, out| {
            m.merge_buckets(buckets, (pass > 0).then_some(voxel), out)
        })
    }

    /// Run `merge(self, voxel, pass, out)` with coarser voxels until `out` fits `budget`
    /// (at most four passes), then decimate.
    fn coarsen_to_budget(
        &mut self,
        voxel_m: f32,
        budget: usize,
        points_in: usize,
        out: &mut WorldCloud,
        mut merge: impl FnMut(&mut Self, f32, u32, &mut WorldCloud),
    ) -> MergeReport {
        let mut voxel = voxel_m;
        let mut passes = 0;
        loop {
            merge(self, voxel, passes, out);
            passes += 1;
            if out.len() <= budget || passes == 4 {
                break;
            }
            voxel *= ((out.len() as f32 / budget.max(1) as f32).sqrt() * 1.05).max(1.05);
        }
        let before = out.len();
        decimate(out, budget);
        MergeReport {
            points_in,
            points_out: out.len(),
            voxel_m: voxel,
            passes,
            decimated: before - out.len(),
        }
    }
}

/// Keep at most `budget` points, evenly spread through the cloud's order.
pub fn decimate(cloud: &mut WorldCloud, budget: usize) {
    let n = cloud.len();
    if n <= budget {
        return;
    }
    let c = &mut cloud.cloud;
    for k in 0..budget {
        let i = k * n / budget;
        c.positions[k] = c.positions[i];
        c.colors[k] = c.colors[i];
        c.normals[k] = c.normals[i];
        cloud.cameras[k] = cloud.cameras[i];
    }
    c.positions.truncate(budget);
    c.colors.truncate(budget);
    c.normals.truncate(budget);
    cloud.cameras.truncate(budget);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merge_averages_points_within_a_voxel() {
        let mut c = WorldCloud::default();
        c.push(Vec3::new(0.001, 0.001, 0.001), [10, 20, 30], Vec3::Z, 2);
        c.push(Vec3::new(0.003, 0.003, 0.003), [30, 40, 50], Vec3::Z, 5);
        c.push(Vec3::new(-0.5, 0.5, 0.5), [1, 2, 3], Vec3::ZERO, 1);
        c.push(Vec3::new(f32::NAN, 0.0, 0.0), [1, 2, 3], Vec3::ZERO, 1);
        let (mut m, mut out) = (VoxelMerger::default(), WorldCloud::default());
        m.merge(&c, 0.005, &mut out);
        assert_eq!(out.len(), 2);
        let far = out
            .cloud
            .positions
            .iter()
            .position(|p| p.x < 0.0)
            .expect("far point");
        let near = 1 - far;
        assert!((out.cloud.positions[near] - Vec3::splat(0.002)).length() < 1e-7);
        assert_eq!(out.cloud.colors[near], [20, 30, 40]);
        assert_eq!(out.cloud.normals[near], Vec3::Z);
        assert_eq!((out.cameras[near], out.cameras[far]), (2, 1));
        assert_eq!(out.cloud.normals[far], Vec3::ZERO);
    }

    #[test]
    fn missing_normals_get_the_viewing_ray_or_are_dropped() {
        let centres = [Vec3::new(0.0, 0.0, 2.0), Vec3::new(1.0, 0.0, 0.0)];
        let mut c = WorldCloud::default();
        c.push(Vec3::ZERO, [1; 3], Vec3::ZERO, 0);
        c.push(Vec3::ZERO, [2; 3], Vec3::new(f32::NAN, 0.0, 1.0), 1);
        c.push(Vec3::X, [3; 3], Vec3::ZERO, 1); // at its camera's centre: no ray
        c.push(
            Vec3::Y,
            [4; 3],
            Vec3::new(0.0, f32::INFINITY, 0.0),
            NO_CAMERA,
        );
        c.push(Vec3::splat(f32::NAN), [5; 3], Vec3::ZERO, 0);
        c.push(Vec3::Y, [6; 3], Vec3::new(0.0, 0.0, 3.0), 0); // not unit: normalised
        c.push(Vec3::Y, [7; 3], -Vec3::X, 7); // a good normal needs no camera
        let fill = fill_missing_normals(&mut c, &centres);
        assert_eq!(
            fill,
            NormalFill {
                viewing_ray: 2,
                dropped: 3
            }
        );
        assert_eq!(c.len(), 4);
        assert_eq!(c.cloud.len(), 4);
        assert_eq!(c.cloud.colors, vec![[1; 3], [2; 3], [6; 3], [7; 3]]);
        assert_eq!(c.cameras, vec![0, 1, 0, 7]);
        assert_eq!(c.cloud.normals, vec![Vec3::Z, Vec3::X, Vec3::Z, -Vec3::X]);
        // Nothing left to mend.
        assert_eq!(
            fill_missing_normals(&mut c, &centres),
            NormalFill::default()
        );
    }

    #[test]
    fn cancelling_and_nan_normals_in_a_voxel_are_mended() {
        // One voxel seen from both sides of a thin sheet (its normals cancel), one whose NaN
        // normal must not spoil its neighbour's, and a lone point with no normal.
        let mut c = WorldCloud::default();
        c.push(Vec3::splat(0.001), [0; 3], Vec3::Z, 0);
        c.push(Vec3::splat(0.002), [0; 3], -Vec3::Z, 1);
        c.push(Vec3::new(0.5, 0.001, 0.001), [0; 3], Vec3::X, 1);
        c.push(Vec3::new(0.501, 0.001, 0.001), [0; 3], Vec3::NAN, 0);
        c.push(Vec3::new(-0.5, 0.0, 0.0), [0; 3], Vec3::ZERO, 1);
        // Nearly opposite: the sum's direction is rounding noise.
        c.push(Vec3::new(0.0, 0.3, 0.0), [0; 3], Vec3::Z, 1);
        let tilted = Vec3::new(1e-5, 0.0, -1.0).normalize();
        c.push(Vec3::new(0.0, 0.301, 0.0), [0; 3], tilted, 0);
        let centres = [Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.0, 0.0, -1.0)];
        let mut m = VoxelMerger::default();
        let mut b = Bucketed::default();
        b.build(&c, 0.005, 2);
        for bucketed in [false, true] {
            let mut out = WorldCloud::default();
            if bucketed {
                m.merge_buckets_within_budget(&[&b], 100, &mut out);
            } else {
                m.merge(&c, 0.005, &mut out);
            }
            assert_eq!(out.len(), 4);
            assert_eq!(
                out.cloud
                    .normals
                    .iter()
                    .filter(|n| **n == Vec3::ZERO)
                    .count(),
                3
            );
            let fill = fill_missing_normals(&mut out, &centres);
            assert_eq!(
                fill,
                NormalFill {
                    viewing_ray: 3,
                    dropped: 0
                }
            );
            for ((p, n), k) in out
                .cloud
                .positions
                .iter()
                .zip(&out.cloud.normals)
                .zip(&out.cameras)
            {
                assert!((n.length() - 1.0).abs() < 1e-6, "{p} {n}");
                if p.x > 0.4 {
                    assert_eq!(*n, Vec3::X);
                } else {
                    let ray = (centres[*k as usize] - *p).normalize();
                    assert!(n.distance(ray) < 1e-6, "{p}: {n} against {ray}");
                }
            }
        }
    }

    #[test]
    fn shares_split_the_voxels_without_changing_them() {
        let mut rng = holorig_core::rng::Rng::new(3);
        let mut c = WorldCloud::default();
        for _ in 0..50_000 {
            let p = Vec3::new(
                rng.uniform() as f32,
                rng.uniform() as f32,
                0.2 * rng.uniform() as f32,
            );
            c.push(p, [1, 2, 3], Vec3::Z, 0);
        }
        let mut counts = Vec::new();
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            let (mut m, mut out) = (VoxelMerger::default(), WorldCloud::default());
            pool.install(|| m.merge(&c, 0.01, &mut out));
            let mut keys: Vec<u64> = out
                .cloud
                .positions
                .iter()
                .filter_map(|p| voxel_key(*p, 100.0))
                .collect();
            keys.sort_unstable();
            counts.push(keys);
        }
        assert!(counts[0].len() > 10_000);
        assert_eq!(counts[0], counts[1]);
        assert_eq!(counts[0], counts[2]);
    }

    /// The same voxels with the same means, to rounding (partial sums add in another order).
    fn same_voxels(a: &WorldCloud, b: &WorldCloud, inv: f32) -> bool {
        let sorted = |c: &WorldCloud| {
            let mut v: Vec<(u64, Vec3)> = c
                .cloud
                .positions
                .iter()
                .filter_map(|p| Some((voxel_key(*p, inv)?, *p)))
                .collect();
            v.sort_unstable_by_key(|e| e.0);
            v
        };
        let (a, b) = (sorted(a), sorted(b));
        a.len() == b.len()
            && a.iter()
                .zip(&b)
                .all(|(x, y)| x.0 == y.0 && x.1.distance(y.1) < 1e-6)
    }

    #[test]
    fn bucketed_merge_equals_the_plain_one() {
        let mut a = WorldCloud::default();
        let mut b = WorldCloud::default();
        for i in 0..2000 {
            let p = Vec3::new(i as f32 * 1e-3, (i % 37) as f32 * 2e-3, 1.0);
            a.push(p, [10, 20, 30], Vec3::Z, 0);
            b.push(p + Vec3::splat(1e-3), [30, 20, 10], Vec3::Z, 1);
        }
        let (mut ba, mut bb) = (Bucketed::default(), Bucketed::default());
        ba.begin(0, 0.005, 2);
        for (i, p) in a.cloud.positions.iter().enumerate() {
            ba.add(*p, a.cloud.normals[i], a.cloud.colors[i]);
        }
        bb.build(&b, 0.005, 2);
        assert_eq!((ba.points(), bb.points()), (2000, 2000));
        assert!(ba.voxels() < 2000);
        let mut m = VoxelMerger::default();
        let (mut plain, mut fast) = (WorldCloud::default(), WorldCloud::default());
        let r = m.merge_within_budget(&[&a, &b], 0.005, 1_000_000, &mut plain);
        let f = m.merge_buckets_within_budget(&[&ba, &bb], 1_000_000, &mut fast);
        assert!(same_voxels(&plain, &fast, 200.0));
        assert_eq!((r.points_in, r.points_out), (f.points_in, f.points_out));
        // Each voxel keeps the camera of its first point.
        let first_b = fast.cameras.iter().filter(|c| **c == 1).count();
        let plain_b = plain.cameras.iter().filter(|c| **c == 1).count();
        assert_eq!(first_b, plain_b);
        // An emptied camera contributes nothing.
        bb.clear();
        m.merge_buckets_within_budget(&[&ba, &bb], 1_000_000, &mut fast);
        m.merge_within_budget(&[&a], 0.005, 1_000_000, &mut plain);
        assert!(same_voxels(&plain, &fast, 200.0));
    }

    #[test]
    fn a_long_run_in_one_voxel_is_split_and_merged_whole() {
        // 1000 consecutive points in one voxel: a run sums at most 255 (its colour sums are
        // 16-bit), so they make four runs, which the merge sums into one point.
        let mut c = WorldCloud::default();
        for i in 0..1000 {
            let p = Vec3::new(0.0011 + (i % 10) as f32 * 1e-4, 0.0012, 0.0013);
            c.push(p, [255, (i % 2) as u8 * 255, 128], Vec3::Z, 3);
        }
        let mut b = Bucketed::default();
        b.build(&c, 0.005, 2);
        assert_eq!((b.points(), b.voxels()), (1000, 4));
        let (mut m, mut out) = (VoxelMerger::default(), WorldCloud::default());
        m.merge_buckets_within_budget(&[&b], 1_000_000, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(out.cloud.colors[0], [255, 128, 128]);
        assert_eq!(out.cameras[0], 3);
        let mean = c.cloud.positions.iter().sum::<Vec3>() / 1000.0;
        assert!(out.cloud.positions[0].distance(mean) < 1e-7);
        assert_eq!(out.cloud.normals[0], Vec3::Z);
    }

    #[test]
    fn coarse_passes_of_buckets_respect_the_budget() {
        let mut c = WorldCloud::default();
        for i in 0..400 {
            for j in 0..400 {
                let p = Vec3::new(i as f32 * 1e-3, j as f32 * 1e-3, 1.0);
                c.push(p, [100, 100, 100], Vec3::Z, 0);
            }
        }
        let mut b = Bucketed::default();
        b.build(&c, 0.002, 2);
        let (mut m, mut out) = (VoxelMerger::default(), WorldCloud::default());
        let r = m.merge_buckets_within_budget(&[&b], 10_000, &mut out);
        assert!(out.len() <= 10_000 && out.len() > 5_000, "{r:?}");
        assert!(r.passes >= 2 && r.voxel_m > 0.003, "{r:?}");
        assert_eq!(r.points_in, 160_000);
        assert!(out.cloud.positions.iter().all(|p| p.is_finite()));
        assert!(
            out.cloud
                .normals
                .iter()
                .all(|n| (n.length() - 1.0).abs() < 1e-5)
        );
    }

    #[test]
    fn budget_coarsens_the_voxel_then_decimates() {
        // A 1 m x 1 m plane sampled every millimetre: 1M points.
        let mut c = WorldCloud::default();
        for i in 0..1000 {
            for j in 0..1000 {
                c.push(
                    Vec3::new(i as f32 * 1e-3, j as f32 * 1e-3, 1.0),
                    [100, 100, 100],
                    Vec3::Z,
                    0,
                );
            }
        }
        let (mut m, mut out) = (VoxelMerger::default(), WorldCloud::default());
        let r = m.merge_within_budget(&[&c], 0.002, 10_000, &mut out);
        assert!(out.len() <= 10_000, "{r:?}");
        // Coarsening, not decimation, did most of the work.
        assert!(r.voxel_m >= 0.009 && r.passes >= 2, "{r:?}");
        assert!(out.len() > 5_000, "{r:?}");
        assert!(out.cloud.positions.iter().all(|p| p.is_finite()));
        let r = m.merge_within_budget(&[&c], 0.002, 1_000_000, &mut out);
        assert_eq!((r.passes, r.decimated, out.len()), (1, 0, 250_000));
    }
}
