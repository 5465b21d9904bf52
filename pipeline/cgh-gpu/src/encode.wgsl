// Phase-only encoding on the GPU, the rule of holorig_cgh::encode_phase_only: bin =
// floor(256 frac(arg / 2 pi)), grey = lut[bin] of the entry's wavelength; a zero or non-finite
// value is phase 0. Each invocation packs four pixels of a row into one u32 (little-endian bytes);
// rows are padded to a multiple of 256 bytes so that the buffer copies straight into a texture.

struct Params {
    width: u32,
    height: u32,
    row_words: u32,
    colours: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> field: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read> luts: array<u32>;
@group(0) @binding(3) var<storage, read_write> levels: array<u32>;

const PI2: f32 = 6.283185307179586;

@compute @workgroup_size(64, 1, 1)
fn encode(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w4 = gid.x;
    let v = gid.y;
    let b = gid.z;
    if (w4 >= params.row_words || v >= params.height) {
        return;
    }
    var word = 0u;
    for (var k = 0u; k < 4u; k++) {
        let u = w4 * 4u + k;
        if (u < params.width) {
            let f = field[(b * params.height + v) * params.width + u];
            var bin = 0u;
            // f != f is true only for NaN; abs(..) < inf excludes infinities.
            let finite = f.x == f.x && f.y == f.y && abs(f.x) < 3.0e38 && abs(f.y) < 3.0e38;
            if (finite && (f.x != 0.0 || f.y != 0.0)) {
                var t = atan2(f.y, f.x) / PI2;
                if (t < 0.0) {
                    t += 1.0;
                }
                bin = min(u32(t * 256.0), 255u);
            }
            word |= (luts[(b % params.colours) * 256u + bin] & 0xffu) << (8u * k);
        }
    }
    levels[(b * params.height + v) * params.row_words + w4] = word;
}
