// The first step of a batched complex FFT of M = 3·M' points per row (M' a power of two),
// by decimation in time: point x[3j + r] of each row moves to r·M' + j, so that the three
// M'-point sub-sequences lie one after another for the power-of-two passes; `fft_radix3`
// then combines their transforms. `fft_common.wgsl` is prepended (`half` is M).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> src: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read_write> dst: array<vec2<f32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * params.row_stride;
    let m = params.half;
    if (idx >= params.n_records * m) {
        return;
    }
    let row = idx / m;
    let k = idx % m;
    let sub = m / 3u;
    dst[idx] = src[row * m + 3u * (k % sub) + k / sub];
}
