// One radix-2 Stockham pass (stage t ≥ 1) of the batched half-length complex FFT, global
// memory to global memory; the output after the last stage is in natural order. With
// s = 2^t and j = q + s·p (q < s): a = x[j], b = x[j + M/2],
// y[q + 2s·p] = a + b, y[q + 2s·p + s] = (a - b)·exp(-2πi·p·2^(t+1)/n).
// `fft_common.wgsl` is prepended.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/n), k < M
@group(0) @binding(2) var<storage, read> src: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> dst: array<vec2<f32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let at = butterfly_of(gid.x + gid.y * params.row_stride);
    let row = at.x;
    let j = at.y;
    if (row == 0xffffffffu) {
        return;
    }
    let t = params.stage;
    let s = 1u << t;
    let p = j >> t;
    let q = j & (s - 1u);
    let base = row * params.half;
    let a = src[base + j];
    let b = src[base + j + params.half / 2u];
    let out = base + q + 2u * s * p;
    dst[out] = a + b;
    dst[out + s] = cmul(a - b, twiddles[p << (t + 1u)]);
}
