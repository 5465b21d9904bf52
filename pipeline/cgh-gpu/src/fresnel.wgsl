// Fresnel point-source hologram, batched: workgroup (x, y) is a 32 x 32 pixel tile (16 x 16
// invocations, each a 2 x 2 block of pixels), z the batch entry (viewer x wavelength).
// H(u, v) = sum_i X_i(u) Y_i(v), the separable kernel: per chunk of points the workgroup
// tabulates X over its 32 columns and amplitude-scaled Y over its 32 rows in workgroup memory
// (64 cis evaluations per point instead of 1024), then every pixel accumulates one complex
// product per point. The zone is the product of the column and row ranges, so a table
// entry outside it is zero.
//
// A workgroup loops only over the points whose zone meets its tile, binned on the CPU (lib.rs,
// `HostTables`): first the entry's `full` records, whose zones meet every tile (all of them with
// the full zone), taken straight from `points`, then its tile's list of record indices.
//
// Phases arrive reduced by the CPU in f64 (see lib.rs, `PointRecord`): for an integer pixel offset
// d from the point's reference pixel, cycles = alpha d^2 + beta d + gamma. alpha d^2 is the large
// term (thousands of cycles over a full-zone hologram), so it is taken exactly: alpha_hi has 12
// significant bits and d^2 is split into 12-bit pieces, each product then exact in f32 and reduced
// modulo 1 without loss; alpha_lo = alpha - alpha_hi (about 2^-12 alpha) is multiplied plainly.

struct Point {
    uc: i32,
    vc: i32,
    u0: u32,
    u1: u32,
    v0: u32,
    v1: u32,
    alpha_hi: f32,
    alpha_lo: f32,
    beta_x: f32,
    beta_y: f32,
    gamma: f32,
    amp: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
    pad3: u32,
}

struct Batch {
    // First record of the entry; its first `full` records meet every tile.
    offset: u32,
    full: u32,
    // Index in `lists` of the entry's tile table: tile t's list is lists[lists[tiles + t]] up to
    // lists[lists[tiles + t + 1]] (exclusive), tiles row-major.
    tiles: u32,
    pad0: u32,
}

struct Params {
    width: u32,
    height: u32,
    batches: u32,
    pad0: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> batches: array<Batch>;
@group(0) @binding(2) var<storage, read> points: array<Point>;
@group(0) @binding(3) var<storage, read> lists: array<u32>;
@group(0) @binding(4) var<storage, read_write> field: array<vec2<f32>>;

const TILE: u32 = 32u;
const HALF: u32 = 16u;
const CHUNK: u32 = 32u;
const THREADS: u32 = 256u;
const PI2: f32 = 6.283185307179586;

var<workgroup> xs: array<vec2<f32>, 1024>;
var<workgroup> ys: array<vec2<f32>, 1024>;
// Record index of each point of the chunk.
var<workgroup> chunk: array<u32, 32>;

// (cos, sin) of 2 pi t for |t| <= a few cycles: quadrant reduction, then Taylor series on
// [-pi/4, pi/4] (errors below 4e-7), independent of the driver's own sin/cos precision.
fn cis_cycles(t: f32) -> vec2<f32> {
    let r0 = t - round(t);
    let q = round(4.0 * r0);
    let th = PI2 * (r0 - 0.25 * q);
    let t2 = th * th;
    let s = th * (1.0 + t2 * (-1.0 / 6.0 + t2 * (1.0 / 120.0 + t2 * (-1.0 / 5040.0))));
    let c = 1.0 + t2 * (-0.5 + t2 * (1.0 / 24.0 + t2 * (-1.0 / 720.0 + t2 * (1.0 / 40320.0))));
    let k = i32(q) & 3;
    if (k == 0) {
        return vec2<f32>(c, s);
    } else if (k == 1) {
        return vec2<f32>(-s, c);
    } else if (k == 2) {
        return vec2<f32>(-c, -s);
    }
    return vec2<f32>(s, -c);
}

// alpha d^2 + beta d + gamma cycles, the d^2 term exact (|d| < 65536).
fn chirp_cycles(d: i32, alpha_hi: f32, alpha_lo: f32, beta: f32, gamma: f32) -> f32 {
    let ad = u32(abs(d));
    let n = ad * ad;
    let n0 = f32(n & 0xfffu);
    let n1 = f32((n >> 12u) & 0xfffu);
    let n2 = f32(n >> 24u);
    let p0 = fract(alpha_hi * n0);
    let p1 = fract(alpha_hi * n1 * 4096.0);
    let p2 = fract(alpha_hi * n2 * 16777216.0);
    return (p0 + p1 + p2) + alpha_lo * f32(n) + beta * f32(d) + gamma;
}

@compute @workgroup_size(16, 16, 1)
fn fresnel(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let batch = batches[wg.z];
    let tu0 = wg.x * TILE;
    let tv0 = wg.y * TILE;
    let tile = batch.tiles + wg.y * ((params.width + TILE - 1u) / TILE) + wg.x;
    let list0 = lists[tile];
    let total = batch.full + (lists[tile + 1u] - list0);
    // Each invocation sums a 2 x 2 register block: columns lid.x and lid.x + 16, rows lid.y and
    // lid.y + 16 of the tile (16 apart, so that neighbouring invocations read neighbouring table
    // entries). Four products per four table reads, where one pixel an invocation took two.
    var a00 = vec2<f32>(0.0, 0.0);
    var a01 = vec2<f32>(0.0, 0.0);
    var a10 = vec2<f32>(0.0, 0.0);
    var a11 = vec2<f32>(0.0, 0.0);
    for (var base = 0u; base < total; base += CHUNK) {
        let n = min(CHUNK, total - base);
        if (li < n) {
            let k = base + li;
            if (k < batch.full) {
                chunk[li] = batch.offset + k;
            } else {
                chunk[li] = lists[list0 + k - batch.full];
            }
        }
        workgroupBarrier();
        for (var k = li; k < CHUNK * TILE; k += THREADS) {
            let j = k / TILE;
            let c = k % TILE;
            var xv = vec2<f32>(0.0, 0.0);
            var yv = vec2<f32>(0.0, 0.0);
            if (j < n) {
                let p = points[chunk[j]];
                let u = tu0 + c;
                let v = tv0 + c;
                if (u >= p.u0 && u < p.u1) {
                    xv = cis_cycles(chirp_cycles(i32(u) - p.uc, p.alpha_hi, p.alpha_lo, p.beta_x, 0.0));
                }
                if (v >= p.v0 && v < p.v1) {
                    yv = p.amp * cis_cycles(chirp_cycles(i32(v) - p.vc, p.alpha_hi, p.alpha_lo, p.beta_y, p.gamma));
                }
            }
            xs[k] = xv;
            ys[k] = yv;
        }
        workgroupBarrier();
        for (var j = 0u; j < n; j++) {
            let x0 = xs[j * TILE + lid.x];
            let x1 = xs[j * TILE + lid.x + HALF];
            let y0 = ys[j * TILE + lid.y];
            let y1 = ys[j * TILE + lid.y + HALF];
            a00 += cmul(x0, y0);
            a01 += cmul(x1, y0);
            a10 += cmul(x0, y1);
            a11 += cmul(x1, y1);
        }
        workgroupBarrier();
    }
    store(wg.z, tu0 + lid.x, tv0 + lid.y, a00);
    store(wg.z, tu0 + lid.x + HALF, tv0 + lid.y, a01);
    store(wg.z, tu0 + lid.x, tv0 + lid.y + HALF, a10);
    store(wg.z, tu0 + lid.x + HALF, tv0 + lid.y + HALF, a11);
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// Writes pixel (u, v) of batch entry z where it is inside the hologram.
fn store(z: u32, u: u32, v: u32, value: vec2<f32>) {
    if (u < params.width && v < params.height) {
        field[(z * params.height + v) * params.width + u] = value;
    }
}
