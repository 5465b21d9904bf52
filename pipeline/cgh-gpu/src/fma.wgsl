// f32 FMA throughput: every invocation runs `iterations` rounds of eight independent vec4
// multiply-adds (32 FMAs, 64 flops a round), so the rate is bound by the ALUs, not by memory.
// The result is stored so that the compiler keeps the work.

struct Params {
    iterations: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read_write> sink: array<vec4<f32>>;

@compute @workgroup_size(256, 1, 1)
fn fma_rate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = f32(gid.x) * 1.0e-7;
    var a0 = vec4<f32>(s, s + 0.1, s + 0.2, s + 0.3);
    var a1 = a0 + 0.01;
    var a2 = a0 + 0.02;
    var a3 = a0 + 0.03;
    var a4 = a0 + 0.04;
    var a5 = a0 + 0.05;
    var a6 = a0 + 0.06;
    var a7 = a0 + 0.07;
    let m = vec4<f32>(0.999999);
    let c = vec4<f32>(1.0e-6);
    for (var i = 0u; i < params.iterations; i++) {
        a0 = fma(a0, m, c);
        a1 = fma(a1, m, c);
        a2 = fma(a2, m, c);
        a3 = fma(a3, m, c);
        a4 = fma(a4, m, c);
        a5 = fma(a5, m, c);
        a6 = fma(a6, m, c);
        a7 = fma(a7, m, c);
    }
    sink[gid.x] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7;
}
