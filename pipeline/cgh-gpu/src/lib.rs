//! holorig-cgh-gpu: the CGH on a GPU through wgpu compute (Vulkan; lavapipe in CI).
//!
//! * [`Gpu`] (holorig-gpu's, re-exported): the adapter, device and queue, chosen by name
//!   ([`Gpu::open`], or the `HOLORIG_GPU_ADAPTER` variable through [`Gpu::from_env`]), the same
//!   one the SLM window opens; [`GpuCgh::new`] takes its device and queue.
//! * [`GpuCgh`]: the fast exact Fresnel sum of holorig-cgh (paper eq. 8, Nyquist or full zone),
//!   batched over viewers x wavelengths in one dispatch, the field kept in a [`wgpu::Buffer`];
//!   each 32 x 32 pixel tile sums only the points whose zone box meets it (binned on the CPU);
//!   phase-only encoding to 8-bit levels on the GPU ([`GpuCgh::encode_phase`]) with the
//!   [`PhaseLut`] of each wavelength, copied into the caller's texture without a trip through host
//!   memory ([`GpuCgh::copy_levels_to_texture`]), or read back ([`GpuCgh::read_field`],
//!   [`GpuCgh::read_levels`]) for tests and file sinks.
//! * [`GpuWrp`]: the wavefront-recording-plane method with its heavy part, the sum onto the WRP,
//!   on the GPU and the FFT propagation on the CPU (holorig-cgh's [`WrpCgh::compute_with`]).
//! * [`GpuEngines`]: the GPU as the pipeline's engine factory (fast and WRP on the adapter).
//! * [`measure_f32_flops`]: the adapter's f32 FMA rate, the yardstick for the CGH's rate.
//!
//! Precision (docs/conventions.md): per point, the CPU reduces in f64 what f32 cannot
//! hold: z / lambda modulo one cycle, and the chirp's coefficients relative to an integer
//! reference pixel next to the point's foot. The shader evaluates, for an integer pixel offset d,
//! `alpha d^2 + beta d + gamma` cycles with the large `alpha d^2` term exact (see fresnel.wgsl)
//! and `exp(j 2 pi t)` by its own series, so the field does not depend on the driver's sin/cos.
//!
//! Conventions are holorig-cgh's: pixel (u, v) at ((u - W/2) p, (v - H/2) p) metres, row-major
//! fields. Batch entry `b = view * wavelengths + colour`.

#![warn(missing_docs)]

#[cfg(test)]
mod alloc_tests;
mod engine;

pub use engine::GpuEngines;

use std::time::Instant;

use holorig_cgh::{
    CghError, CghPoint, CghStats, Complex32, HologramGeometry, PhaseLut, Wave, WrpCgh, WrpParams,
    Zone, check_inputs, fresnel_zone_box,
};

pub use holorig_gpu::{ADAPTER_ENV, Gpu};

/// Side of a workgroup's pixel tile (fresnel.wgsl's TILE).
const TILE: u32 = 32;
/// Bytes of one point record (fresnel.wgsl's `Point`).
const RECORD_BYTES: usize = 64;
/// Largest |pixel - reference pixel| the exact chirp handles (d^2 must fit in a u32).
const MAX_OFFSET: i64 = 65_535;

/// Why a GPU call failed. Nothing is written to the caller's output on an error.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No device could be opened ([`Gpu::open`]).
    #[error(transparent)]
    Open(#[from] holorig_gpu::GpuError),
    /// A view's input was refused by the CGH's checks (the point index is in `source`).
    #[error("view {view}: {source}")]
    Input {
        /// Index of the view (its point slice).
        view: usize,
        /// What was wrong.
        source: CghError,
    },
    /// A geometry, wavelength or parameter was refused before any view was looked at.
    #[error(transparent)]
    Cgh(#[from] CghError),
    /// A point is so far outside the hologram that its zone spans more than 65535 pixels from it.
    #[error("view {view}: point {index} is more than {MAX_OFFSET} pixels from part of its zone")]
    PointTooFar {
        /// Index of the view.
        view: usize,
        /// Index of the point in the view's slice.
        index: usize,
    },
    /// The batch (views x wavelengths x pixels) needs a larger buffer than the device allows.
    #[error(
        "the batch needs a {needed} byte buffer, the device allows {allowed} (fewer views, wavelengths or pixels per call)"
    )]
    TooLarge {
        /// Bytes needed.
        needed: u64,
        /// The device's limit, bytes.
        allowed: u64,
    },
    /// A count or index does not match the last computed batch.
    #[error("{what}: got {actual}, expected {expected}")]
    Mismatch {
        /// What was compared.
        what: &'static str,
        /// The value required.
        expected: usize,
        /// The value given.
        actual: usize,
    },
    /// The texture cannot receive the levels (format, usage or size).
    #[error("texture {width}x{height} {format:?}: {reason}")]
    Texture {
        /// Its width, texels.
        width: u32,
        /// Its height, texels.
        height: u32,
        /// Its format.
        format: wgpu::TextureFormat,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// wgpu reported an error (validation, out of memory, lost device, a failed map).
    #[error("GPU: {0}")]
    Wgpu(String),
}

impl GpuError {
    /// This failure as the CGH's error: a point or parameter the CGH refuses stays that error
    /// (its index and value kept); the rest becomes [`CghError::Device`].
    pub fn into_cgh(self) -> CghError {
        match self {
            GpuError::Input { source, .. } | GpuError::Cgh(source) => source,
            e => CghError::Device(e.to_string()),
        }
    }
}

/// What one [`GpuCgh::compute`] did, summed over its batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuStats {
    /// Batch entries (views x wavelengths).
    pub batches: usize,
    /// The CPU method's statistics, summed over the entries: points given, points whose zone
    /// misses the hologram, point-pixel pairs inside the zones.
    pub cgh: CghStats,
}

/// Runs a closure inside a validation + out-of-memory error scope and turns a captured error into
/// [`GpuError::Wgpu`].
fn scoped<T>(device: &wgpu::Device, f: impl FnOnce() -> T) -> Result<T, GpuError> {
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let out = f();
    let v = pollster::block_on(validation.pop());
    let o = pollster::block_on(oom.pop());
    match v.or(o) {
        Some(e) => Err(GpuError::Wgpu(e.to_string())),
        None => Ok(out),
    }
}

fn wait(device: &wgpu::Device) -> Result<(), GpuError> {
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .map(|_| ())
        .map_err(|e| GpuError::Wgpu(e.to_string()))
}

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn uniform_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

/// A compute pipeline of one WGSL entry point whose bindings are a uniform (binding 0) and the
/// storage buffers 1.. (`read_only` each).
struct Kernel {
    layout: wgpu::BindGroupLayout,
    pipeline: wgpu::ComputePipeline,
}

impl Kernel {
    fn new(device: &wgpu::Device, source: &str, entry: &str, read_only: &[bool]) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(entry),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let mut entries = vec![uniform_entry(0)];
        for (i, &r) in read_only.iter().enumerate() {
            entries.push(storage_entry(i as u32 + 1, r));
        }
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(entry),
            entries: &entries,
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(entry),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&pl),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Self { layout, pipeline }
    }

    fn bind(&self, device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &self.layout,
            entries: &entries,
        })
    }
}

/// A device buffer that grows to the largest size asked of it (never shrinks).
struct Grow {
    buffer: Option<wgpu::Buffer>,
    usage: wgpu::BufferUsages,
    label: &'static str,
}

impl Grow {
    fn new(label: &'static str, usage: wgpu::BufferUsages) -> Self {
        Self {
            buffer: None,
            usage,
            label,
        }
    }

    /// The buffer, at least `size` bytes; true when it was (re)allocated.
    fn ensure(&mut self, device: &wgpu::Device, size: u64) -> bool {
        let size = size.max(16).next_multiple_of(16);
        if self.buffer.as_ref().is_some_and(|b| b.size() >= size) {
            return false;
        }
        self.buffer = Some(device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(self.label),
            size,
            usage: self.usage,
            mapped_at_creation: false,
        }));
        true
    }

    fn get(&self) -> &wgpu::Buffer {
        self.buffer.as_ref().expect("ensure() runs before get()")
    }
}

/// The batch the last [`GpuCgh::compute`] left in the field buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Layout {
    geom: HologramGeometry,
    batches: usize,
    colours: usize,
}

/// The GPU CGH on a caller's device: the fast exact Fresnel sum batched over views and
/// wavelengths, phase encoding, and the outputs as GPU buffers.
///
/// Device buffers, bind groups and the host staging vectors are reused: a call with no more
/// points, tile-list entries and batch entries than an earlier one allocates nothing of ours,
/// on the host or the GPU (wgpu's own bookkeeping per submit aside).
pub struct GpuCgh {
    device: wgpu::Device,
    queue: wgpu::Queue,
    fresnel: Kernel,
    encode: Kernel,
    params: wgpu::Buffer,
    encode_params: wgpu::Buffer,
    batches: Grow,
    points: Grow,
    lists: Grow,
    field: Grow,
    luts: Grow,
    levels: Grow,
    staging: Grow,
    fresnel_bind: Option<wgpu::BindGroup>,
    encode_bind: Option<wgpu::BindGroup>,
    host: HostTables,
    lut_bytes: Vec<u8>,
    layout: Option<Layout>,
    encoded: bool,
}

impl std::fmt::Debug for GpuCgh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuCgh")
            .field("layout", &self.layout)
            .finish_non_exhaustive()
    }
}

/// One point's record for fresnel.wgsl, reduced in f64 on the CPU. For an integer offset
/// d = u - uc (or v - vc) the chirp is `alpha (d + e)^2` cycles, e the foot's sub-pixel offset
/// from the reference pixel: `alpha d^2 + beta d + alpha e^2`, the constant parts of both axes
/// and z / lambda folded into gamma modulo one cycle.
fn push_record(
    out: &mut Vec<u8>,
    pt: &CghPoint,
    geom: &HologramGeometry,
    lambda: f64,
    ((u0, u1), (v0, v1)): ((usize, usize), (usize, usize)),
) -> Option<()> {
    let p = geom.pitch_m;
    let axis = |c: f64, n: u32, lo: usize, hi: usize| -> Option<(i32, f64)> {
        let r = (c / p + f64::from(n) / 2.0).round();
        if !r.is_finite() || r.abs() >= f64::from(i32::MAX) {
            return None;
        }
        let r = r as i64;
        // The far ends of the zone must be within MAX_OFFSET of the reference pixel.
        if (lo as i64 - r).abs() > MAX_OFFSET || (hi as i64 - 1 - r).abs() > MAX_OFFSET {
            return None;
        }
        let e = ((r as f64 - f64::from(n) / 2.0) * p - c) / p;
        Some((r as i32, e))
    };
    let (uc, ex) = axis(pt.x_m, geom.width, u0, u1)?;
    let (vc, ey) = axis(pt.y_m, geom.height, v0, v1)?;
    let alpha = p * p / (2.0 * lambda * pt.z_m);
    // 12 significant bits: alpha_hi times a 12-bit integer is exact in f32.
    let alpha_hi = f64::from_bits(alpha.to_bits() & !((1u64 << 41) - 1));
    let alpha_lo = alpha - alpha_hi;
    let gamma = reduce_cycles(reduce_cycles(pt.z_m / lambda) + alpha * ex * ex + alpha * ey * ey);
    let words: [u32; 16] = [
        uc as u32,
        vc as u32,
        u0 as u32,
        u1 as u32,
        v0 as u32,
        v1 as u32,
        (alpha_hi as f32).to_bits(),
        (alpha_lo as f32).to_bits(),
        ((2.0 * alpha * ex) as f32).to_bits(),
        ((2.0 * alpha * ey) as f32).to_bits(),
        (gamma as f32).to_bits(),
        pt.amplitude.to_bits(),
        0,
        0,
        0,
        0,
    ];
    for w in words {
        out.extend_from_slice(&w.to_le_bytes());
    }
    Some(())
}

/// A phase in cycles less its nearest integer, in f64 (the step f32 cannot take).
fn reduce_cycles(t: f64) -> f64 {
    t - t.round()
}

/// Four words as the 16 little-endian bytes of a uniform block.
fn le_block(words: [u32; 4]) -> [u8; 16] {
    let mut b = [0; 16];
    for (c, w) in b.chunks_exact_mut(4).zip(words) {
        c.copy_from_slice(&w.to_le_bytes());
    }
    b
}

fn le_words(words: &[u32], out: &mut Vec<u8>) {
    out.clear();
    for w in words {
        out.extend_from_slice(&w.to_le_bytes());
    }
}

/// Bytes of one encoded row in the levels buffer: the width, padded for texture copies.
fn row_bytes(width: u32) -> u32 {
    width.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
}

/// The host side of a batch, built per [`GpuCgh::compute`] into vectors kept between calls (they
/// only grow), so that the steady state allocates nothing.
///
/// Per entry, its records are laid out with the points whose zone meets every tile first (the
/// `full` ones: every tile takes them, no list needed; with [`Zone::Full`] that is all of them),
/// then the others, each listed in the tile lists of the tiles its zone box meets: a counting
/// sort, `lists[tiles + t] .. lists[tiles + t + 1]` the range of tile t's record indices.
#[derive(Default)]
struct HostTables {
    /// Point records (fresnel.wgsl's `Point`), every entry's, the full ones of each entry first.
    records: Vec<u8>,
    /// The entry's records whose zone misses some tile, before they are appended to `records`.
    partial: Vec<u8>,
    /// Tile range (tu0, tu1, tv0, tv1), end exclusive, of each of `partial`'s records.
    boxes: Vec<[u32; 4]>,
    /// Per entry: first record, full records, start of its tile table in `lists`, 0.
    table: Vec<u32>,
    /// Per entry: `tiles + 1` list starts (absolute indices into `lists`), then the lists.
    lists: Vec<u32>,
    /// Next free slot of each tile's list during the counting sort.
    cursor: Vec<u32>,
    /// Little-endian bytes of `table` or `lists` on their way to the GPU.
    bytes: Vec<u8>,
}

impl HostTables {
    /// Reduces every entry's points (f64) into records and bins them into tile lists, refusing
    /// lists of more than `allowed` bytes ([`GpuError::TooLarge`]) before they are made.
    fn stage<'p>(
        &mut self,
        (views, colours): (usize, usize),
        entry: impl Fn(usize, usize) -> (&'p [CghPoint], f64),
        geom: &HologramGeometry,
        zone: Zone,
        allowed: u64,
        stats: &mut GpuStats,
    ) -> Result<(), GpuError> {
        let (tx, ty) = (geom.width.div_ceil(TILE), geom.height.div_ceil(TILE));
        let tiles = (tx * ty) as usize;
        self.records.clear();
        self.table.clear();
        self.lists.clear();
        for view in 0..views {
            for colour in 0..colours {
                let (pts, lambda) = entry(view, colour);
                let first = self.records.len() / RECORD_BYTES;
                self.partial.clear();
                self.boxes.clear();
                stats.cgh.points += pts.len();
                for (index, pt) in pts.iter().enumerate() {
                    let Some(zb) = fresnel_zone_box(pt, geom, lambda, zone) else {
                        stats.cgh.skipped_outside += 1;
                        continue;
                    };
                    let ((u0, u1), (v0, v1)) = zb;
                    // Tiles met by [u0, u1) x [v0, v1): the kernel's old per-tile test.
                    let span = |lo: usize, hi: usize, n: u32| {
                        let a = (lo as u64 / u64::from(TILE)).min(u64::from(n)) as u32;
                        let b = (hi as u64).div_ceil(u64::from(TILE)).min(u64::from(n)) as u32;
                        (a, b.max(a))
                    };
                    let (tu0, tu1) = span(u0, u1, tx);
                    let (tv0, tv1) = span(v0, v1, ty);
                    let full = tu0 == 0 && tu1 == tx && tv0 == 0 && tv1 == ty;
                    let out = if full {
                        &mut self.records
                    } else {
                        self.boxes.push([tu0, tu1, tv0, tv1]);
                        &mut self.partial
                    };
                    push_record(out, pt, geom, lambda, zb)
                        .ok_or(GpuError::PointTooFar { view, index })?;
                    stats.cgh.point_pixels += ((u1 - u0) * (v1 - v0)) as u64;
                }
                let full = self.records.len() / RECORD_BYTES - first;
                let start = self.lists.len();
                self.table
                    .extend_from_slice(&[first as u32, full as u32, start as u32, 0]);
                self.records.extend_from_slice(&self.partial);
                self.bin(first + full, start, tiles, tx, allowed)?;
            }
        }
        Ok(())
    }

    /// The tile lists of the entry's partial records (`boxes`, record indices from `first`),
    /// appended to `lists` at `start`: counts, prefix sums into starts, then the indices.
    fn bin(
        &mut self,
        first: usize,
        start: usize,
        tiles: usize,
        tx: u32,
        allowed: u64,
    ) -> Result<(), GpuError> {
        let each = |b: &[u32; 4], f: &mut dyn FnMut(usize)| {
            for tv in b[2]..b[3] {
                for tu in b[0]..b[1] {
                    f((tv * tx + tu) as usize);
                }
            }
        };
        self.cursor.clear();
        self.cursor.resize(tiles, 0);
        let cursor = &mut self.cursor;
        for b in &self.boxes {
            each(b, &mut |t| cursor[t] += 1);
        }
        let listed: u64 = cursor.iter().map(|&c| u64::from(c)).sum();
        let needed = (start + tiles + 1) as u64 * 4 + listed * 4;
        // u32 indices in the shader; the device's limit is the smaller one in practice.
        if needed > allowed.min(u64::from(u32::MAX)) {
            return Err(GpuError::TooLarge { needed, allowed });
        }
        let mut at = (start + tiles + 1) as u32;
        for c in cursor.iter_mut() {
            let n = *c;
            self.lists.push(at);
            *c = at;
            at += n;
        }
        self.lists.push(at);
        self.lists.resize(at as usize, 0);
        let lists = &mut self.lists;
        for (i, b) in self.boxes.iter().enumerate() {
            each(b, &mut |t| {
                lists[cursor[t] as usize] = (first + i) as u32;
                cursor[t] += 1;
            });
        }
        Ok(())
    }
}

impl GpuCgh {
    /// Builds the pipelines on `device` (a [`Gpu`]'s; the one the SLM window draws with, so that the
    /// levels reach its textures on the same GPU).
    ///
    /// Errors: [`GpuError::Wgpu`] if the shaders are refused.
    pub fn new(device: &wgpu::Device, queue: &wgpu::Queue) -> Result<Self, GpuError> {
        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let uniform = |label| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: 16,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        scoped(device, || Self {
            device: device.clone(),
            queue: queue.clone(),
            fresnel: Kernel::new(
                device,
                include_str!("fresnel.wgsl"),
                "fresnel",
                &[true, true, true, false],
            ),
            encode: Kernel::new(
                device,
                include_str!("encode.wgsl"),
                "encode",
                &[true, true, false],
            ),
            params: uniform("fresnel params"),
            encode_params: uniform("encode params"),
            batches: Grow::new("batches", storage),
            points: Grow::new("points", storage),
            lists: Grow::new("tile lists", storage),
            field: Grow::new("field", storage | wgpu::BufferUsages::COPY_SRC),
            luts: Grow::new("luts", storage),
            levels: Grow::new("levels", storage | wgpu::BufferUsages::COPY_SRC),
            staging: Grow::new(
                "staging",
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            ),
            fresnel_bind: None,
            encode_bind: None,
            host: HostTables::default(),
            lut_bytes: Vec::new(),
            layout: None,
            encoded: false,
        })
    }

    /// Computes the Fresnel field (paper eq. 8, the model of `holorig_cgh::reference_field` in
    /// its Fresnel form) of every view's points at every wavelength (metres) on `geom`, in one
    /// dispatch. `views[k]` holds view k's points in its own hologram frame. The field of entry
    /// `b = k * wavelengths_m.len() + c` stays on the GPU ([`GpuCgh::field_buffer`]) until the next
    /// call; the call returns once the work is queued ([`GpuCgh::wait`] blocks until it is done;
    /// the read-back and encode calls queue behind it).
    ///
    /// Errors (nothing queued): bad geometry or a wavelength; a view's bad point
    /// ([`GpuError::Input`] with the view and the point's index); a point too far outside
    /// ([`GpuError::PointTooFar`]); a batch too large for the device; no views or wavelengths
    /// ([`GpuError::Mismatch`]).
    pub fn compute(
        &mut self,
        views: &[&[CghPoint]],
        geom: &HologramGeometry,
        wavelengths_m: &[f64],
        zone: Zone,
    ) -> Result<GpuStats, GpuError> {
        self.compute_entries(
            (views.len(), wavelengths_m.len()),
            |v, c| (views[v], wavelengths_m[c]),
            geom,
            zone,
        )
    }

    /// Like [`GpuCgh::compute`], with each view's own points per wavelength: `views[k][c]` is
    /// view k's points lit by wavelength c (their amplitudes that colour's), in one dispatch.
    /// Every view has the wavelengths of view 0 in the same order (one LUT each for
    /// [`GpuCgh::encode_phase`]). Entry `b = k * views[0].len() + c`.
    ///
    /// Errors: those of [`GpuCgh::compute`]; a view whose wavelengths differ from view 0's
    /// ([`GpuError::Mismatch`]).
    pub fn compute_waves(
        &mut self,
        views: &[&[Wave<'_>]],
        geom: &HologramGeometry,
        zone: Zone,
    ) -> Result<GpuStats, GpuError> {
        let colours = views.first().map_or(0, |v| v.len());
        for v in views {
            let same = v.len() == colours
                && v.iter()
                    .zip(views[0].iter())
                    .all(|(a, b)| a.wavelength_m.to_bits() == b.wavelength_m.to_bits());
            if !same {
                return Err(GpuError::Mismatch {
                    what: "wavelengths of a view (those of view 0, in order)",
                    expected: colours,
                    actual: v.len(),
                });
            }
        }
        self.compute_entries(
            (views.len(), colours),
            |v, c| (views[v][c].points, views[v][c].wavelength_m),
            geom,
            zone,
        )
    }

    /// The batch of `views x colours` entries, entry (view, colour)'s points and wavelength
    /// given by `entry`.
    fn compute_entries<'p>(
        &mut self,
        (views, colours): (usize, usize),
        entry: impl Fn(usize, usize) -> (&'p [CghPoint], f64),
        geom: &HologramGeometry,
        zone: Zone,
    ) -> Result<GpuStats, GpuError> {
        for (what, n) in [("views", views), ("wavelengths", colours)] {
            if n == 0 {
                return Err(GpuError::Mismatch {
                    what,
                    expected: 1,
                    actual: 0,
                });
            }
        }
        for c in 0..colours {
            check_inputs(&[], geom, entry(0, c).1)?;
        }
        for view in 0..views {
            for c in 0..colours {
                let (pts, lambda) = entry(view, c);
                check_inputs(pts, geom, lambda)
                    .map_err(|source| GpuError::Input { view, source })?;
            }
        }
        let nb = views * colours;
        let field_bytes = nb as u64 * geom.pixels() as u64 * 8;
        let limits = self.device.limits();
        let allowed = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if field_bytes > allowed {
            return Err(GpuError::TooLarge {
                needed: field_bytes,
                allowed,
            });
        }

        let mut stats = GpuStats {
            batches: nb,
            ..GpuStats::default()
        };
        self.host
            .stage((views, colours), entry, geom, zone, allowed, &mut stats)?;
        let h = &mut self.host;
        let points_bytes = h.records.len() as u64;
        let lists_bytes = h.lists.len() as u64 * 4;
        if points_bytes > allowed {
            return Err(GpuError::TooLarge {
                needed: points_bytes,
                allowed,
            });
        }

        let device = self.device.clone();
        scoped(&device, || {
            let mut rebind = self.batches.ensure(&device, h.table.len() as u64 * 4);
            rebind |= self.points.ensure(&device, points_bytes);
            rebind |= self.lists.ensure(&device, lists_bytes);
            rebind |= self.field.ensure(&device, field_bytes);
            if rebind || self.fresnel_bind.is_none() {
                self.fresnel_bind = Some(self.fresnel.bind(
                    &device,
                    &[
                        &self.params,
                        self.batches.get(),
                        self.points.get(),
                        self.lists.get(),
                        self.field.get(),
                    ],
                ));
                // The encode pass reads the field buffer too.
                self.encode_bind = None;
            }
            self.queue.write_buffer(
                &self.params,
                0,
                &le_block([geom.width, geom.height, nb as u32, 0]),
            );
            le_words(&h.table, &mut h.bytes);
            self.queue.write_buffer(self.batches.get(), 0, &h.bytes);
            if !h.records.is_empty() {
                self.queue.write_buffer(self.points.get(), 0, &h.records);
            }
            if !h.lists.is_empty() {
                le_words(&h.lists, &mut h.bytes);
                self.queue.write_buffer(self.lists.get(), 0, &h.bytes);
            }
            let mut enc = device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&self.fresnel.pipeline);
                pass.set_bind_group(0, self.fresnel_bind.as_ref(), &[]);
                pass.dispatch_workgroups(
                    geom.width.div_ceil(TILE),
                    geom.height.div_ceil(TILE),
                    nb as u32,
                );
            }
            self.queue.submit([enc.finish()]);
        })?;
        self.layout = Some(Layout {
            geom: *geom,
            batches: nb,
            colours,
        });
        self.encoded = false;
        Ok(stats)
    }

    /// Blocks until the queued work is done.
    pub fn wait(&self) -> Result<(), GpuError> {
        wait(&self.device)
    }

    /// The field buffer of the last [`GpuCgh::compute`]: entry b's pixel (u, v) is the
    /// `vec2<f32>` (re, im) at index `(b * height + v) * width + u`. `None` before a compute.
    pub fn field_buffer(&self) -> Option<&wgpu::Buffer> {
        self.layout.map(|_| self.field.get())
    }

    /// The levels buffer of the last [`GpuCgh::encode_phase`]: entry b's row v starts at byte
    /// `(b * height + v) * row_bytes`, `row_bytes` the width rounded up to 256, one byte a pixel.
    /// `None` before an encode.
    pub fn levels_buffer(&self) -> Option<(&wgpu::Buffer, u32)> {
        match (self.layout, self.encoded) {
            (Some(l), true) => Some((self.levels.get(), row_bytes(l.geom.width))),
            _ => None,
        }
    }

    fn layout_for(&self, batch: usize) -> Result<Layout, GpuError> {
        let l = self.layout.ok_or(GpuError::Mismatch {
            what: "computed batches",
            expected: 1,
            actual: 0,
        })?;
        if batch >= l.batches {
            return Err(GpuError::Mismatch {
                what: "batch index (expected is the batch count)",
                expected: l.batches,
                actual: batch,
            });
        }
        Ok(l)
    }

    /// Copies `bytes` bytes at `offset` of `src` into host memory through the staging buffer and
    /// hands them to `f`.
    fn read_back(
        &mut self,
        src_is_field: bool,
        offset: u64,
        bytes: u64,
        f: impl FnOnce(&[u8]),
    ) -> Result<(), GpuError> {
        let device = self.device.clone();
        scoped(&device, || {
            self.staging.ensure(&device, bytes);
            let src = if src_is_field {
                self.field.get()
            } else {
                self.levels.get()
            };
            let mut enc = device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(src, offset, self.staging.get(), 0, bytes);
            self.queue.submit([enc.finish()]);
        })?;
        let slice = self.staging.get().slice(..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        wait(&self.device)?;
        rx.recv()
            .map_err(|e| GpuError::Wgpu(e.to_string()))?
            .map_err(|e| GpuError::Wgpu(e.to_string()))?;
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Wgpu(e.to_string()))?;
            f(&view);
        }
        self.staging.get().unmap();
        Ok(())
    }

    /// Reads entry `batch`'s field into `out` (cleared, `width * height` values, row-major).
    ///
    /// Errors: no compute yet or `batch` out of range ([`GpuError::Mismatch`]); a GPU error.
    pub fn read_field(&mut self, batch: usize, out: &mut Vec<Complex32>) -> Result<(), GpuError> {
        let l = self.layout_for(batch)?;
        let n = l.geom.pixels() as u64;
        self.read_back(true, batch as u64 * n * 8, n * 8, |bytes| {
            out.clear();
            out.extend(bytes.chunks_exact(8).map(|c| {
                let re = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                let im = f32::from_le_bytes([c[4], c[5], c[6], c[7]]);
                Complex32::new(re, im)
            }));
        })
    }

    /// Encodes every entry's field as phase-only 8-bit levels on the GPU, by the rule of
    /// `holorig_cgh::encode_phase_only`, with `luts[c]` for wavelength c (one table per wavelength
    /// of the last compute). The levels stay on the GPU ([`GpuCgh::levels_buffer`],
    /// [`GpuCgh::copy_levels_to_texture`], [`GpuCgh::read_levels`]).
    ///
    /// Errors: no compute yet, or `luts.len()` is not the wavelength count
    /// ([`GpuError::Mismatch`]); a GPU error.
    pub fn encode_phase(&mut self, luts: &[PhaseLut]) -> Result<(), GpuError> {
        let l = self.layout_for(0)?;
        if luts.len() != l.colours {
            return Err(GpuError::Mismatch {
                what: "phase LUTs (one per wavelength)",
                expected: l.colours,
                actual: luts.len(),
            });
        }
        let rb = row_bytes(l.geom.width);
        let level_bytes = l.batches as u64 * u64::from(l.geom.height) * u64::from(rb);
        let device = self.device.clone();
        // One u32 a level, as encode.wgsl reads them.
        let lut_bytes = &mut self.lut_bytes;
        lut_bytes.clear();
        for v in luts.iter().flat_map(|t| t.levels.iter()) {
            lut_bytes.extend_from_slice(&u32::from(*v).to_le_bytes());
        }
        scoped(&device, || {
            let mut rebind = self.luts.ensure(&device, lut_bytes.len() as u64);
            rebind |= self.levels.ensure(&device, level_bytes);
            if rebind || self.encode_bind.is_none() {
                self.encode_bind = Some(self.encode.bind(
                    &device,
                    &[
                        &self.encode_params,
                        self.field.get(),
                        self.luts.get(),
                        self.levels.get(),
                    ],
                ));
            }
            self.queue.write_buffer(
                &self.encode_params,
                0,
                &le_block([l.geom.width, l.geom.height, rb / 4, l.colours as u32]),
            );
            self.queue.write_buffer(self.luts.get(), 0, lut_bytes);
            let mut enc = device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&self.encode.pipeline);
                pass.set_bind_group(0, self.encode_bind.as_ref(), &[]);
                pass.dispatch_workgroups((rb / 4).div_ceil(64), l.geom.height, l.batches as u32);
            }
            self.queue.submit([enc.finish()]);
        })?;
        self.encoded = true;
        Ok(())
    }

    fn encoded_layout(&self, batch: usize) -> Result<Layout, GpuError> {
        let l = self.layout_for(batch)?;
        if !self.encoded {
            return Err(GpuError::Mismatch {
                what: "encoded batches (encode_phase after compute)",
                expected: l.batches,
                actual: 0,
            });
        }
        Ok(l)
    }

    /// Reads entry `batch`'s levels into `out` (cleared, `width * height` bytes, row-major).
    ///
    /// Errors: no encode since the last compute, `batch` out of range ([`GpuError::Mismatch`]);
    /// a GPU error.
    pub fn read_levels(&mut self, batch: usize, out: &mut Vec<u8>) -> Result<(), GpuError> {
        let l = self.encoded_layout(batch)?;
        let rb = u64::from(row_bytes(l.geom.width));
        let h = u64::from(l.geom.height);
        let w = l.geom.width as usize;
        self.read_back(false, batch as u64 * h * rb, h * rb, |bytes| {
            out.clear();
            for row in bytes.chunks_exact(rb as usize) {
                out.extend_from_slice(&row[..w]);
            }
        })
    }

    /// Copies entry `batch`'s levels into `texture` (its top-left `width x height`, mip 0, layer
    /// 0) on the GPU: no trip through host memory. The texture must be on this device, `R8Unorm`
    /// or `R8Uint`, with `COPY_DST` usage, at least the hologram's size. Queued, like compute.
    ///
    /// Errors: no encode, `batch` out of range; a texture that does not fit
    /// ([`GpuError::Texture`]); a GPU error.
    pub fn copy_levels_to_texture(
        &mut self,
        batch: usize,
        texture: &wgpu::Texture,
    ) -> Result<(), GpuError> {
        let l = self.encoded_layout(batch)?;
        let bad = |reason| GpuError::Texture {
            width: texture.width(),
            height: texture.height(),
            format: texture.format(),
            reason,
        };
        if !matches!(
            texture.format(),
            wgpu::TextureFormat::R8Unorm | wgpu::TextureFormat::R8Uint
        ) {
            return Err(bad("format must be R8Unorm or R8Uint"));
        }
        if !texture.usage().contains(wgpu::TextureUsages::COPY_DST) {
            return Err(bad("usage lacks COPY_DST"));
        }
        if texture.width() < l.geom.width || texture.height() < l.geom.height {
            return Err(bad("smaller than the hologram"));
        }
        let rb = row_bytes(l.geom.width);
        let device = self.device.clone();
        scoped(&device, || {
            let mut enc = device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_texture(
                wgpu::TexelCopyBufferInfo {
                    buffer: self.levels.get(),
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: batch as u64 * u64::from(l.geom.height) * u64::from(rb),
                        bytes_per_row: Some(rb),
                        rows_per_image: Some(l.geom.height),
                    },
                },
                wgpu::TexelCopyTextureInfo {
                    texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::Extent3d {
                    width: l.geom.width,
                    height: l.geom.height,
                    depth_or_array_layers: 1,
                },
            );
            self.queue.submit([enc.finish()]);
        })
    }
}

/// The WRP method (holorig-cgh's [`WrpCgh`]) with step 1, the short Fresnel sum onto the WRP, on
/// the GPU through a [`GpuCgh`]; step 2, the FFT propagation, stays on the CPU (rustfft).
pub struct GpuWrp {
    wrp: WrpCgh,
    scratch: Vec<Complex32>,
}

impl std::fmt::Debug for GpuWrp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuWrp").finish_non_exhaustive()
    }
}

impl Default for GpuWrp {
    fn default() -> Self {
        Self::new()
    }
}

impl GpuWrp {
    /// Empty scratch.
    pub fn new() -> Self {
        Self {
            wrp: WrpCgh::new(),
            scratch: Vec::new(),
        }
    }

    /// The field of `points` at `wavelength_m` (metres) into `out` (`width * height`, row-major),
    /// as [`WrpCgh::compute`] with `params`, step 1 on `gpu` (its field buffer is overwritten).
    ///
    /// Errors: those of [`WrpCgh::compute`] (as [`GpuError::Cgh`]) and GPU errors.
    pub fn compute(
        &mut self,
        gpu: &mut GpuCgh,
        points: &[CghPoint],
        geom: &HologramGeometry,
        wavelength_m: f64,
        params: &WrpParams,
        out: &mut [Complex32],
    ) -> Result<CghStats, GpuError> {
        let scratch = &mut self.scratch;
        self.wrp.compute_with(
            points,
            geom,
            wavelength_m,
            params,
            &mut |p: &[CghPoint], g: &HologramGeometry, l: f64, o: &mut [Complex32]| {
                let s = gpu
                    .compute(&[p], g, &[l], Zone::Nyquist)
                    .map_err(|e| match e {
                        GpuError::Input { source, .. } => GpuError::Cgh(source),
                        e => e,
                    })?;
                gpu.read_field(0, scratch)?;
                o.copy_from_slice(scratch);
                Ok(s.cgh)
            },
            out,
        )
    }
}

/// The adapter's f32 rate, measured: flops per second (an FMA counts two) of a kernel of
/// independent vec4 FMAs over `invocations` invocations, the best of three timed dispatches after
/// a warm-up. Timed on the host from submit to completion, so a dispatch should run for at least
/// tens of milliseconds (pick `iterations` accordingly: the work is `invocations * iterations *
/// 64` flops).
///
/// Errors: a GPU error.
pub fn measure_f32_flops(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    invocations: u32,
    iterations: u32,
) -> Result<f64, GpuError> {
    let invocations = invocations.next_multiple_of(256).max(256);
    let kernel = scoped(device, || {
        Kernel::new(device, include_str!("fma.wgsl"), "fma_rate", &[false])
    })?;
    let params = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("fma params"),
        size: 16,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let sink = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("fma sink"),
        size: u64::from(invocations) * 16,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let bind = kernel.bind(device, &[&params, &sink]);
    let run = |iters: u32| -> Result<f64, GpuError> {
        queue.write_buffer(&params, 0, &le_block([iters, 0, 0, 0]));
        wait(device)?;
        let t = Instant::now();
        scoped(device, || {
            let mut enc = device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&kernel.pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups(invocations / 256, 1, 1);
            }
            queue.submit([enc.finish()]);
        })?;
        wait(device)?;
        Ok(t.elapsed().as_secs_f64())
    };
    run(iterations.div_ceil(16).max(1))?;
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        best = best.min(run(iterations)?);
    }
    Ok(f64::from(invocations) * f64::from(iterations) * 64.0 / best)
}
