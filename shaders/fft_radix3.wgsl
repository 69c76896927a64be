// The last step of a batched complex FFT of M = 3·M' points per row: with Y_r the M'-point
// transforms of x[3j + r] (`fft_split3`, then the power-of-two passes), at r·M' in each row,
// X[k] = Y_0[k mod M'] + W^k·Y_1[k mod M'] + W^(2k)·Y_2[k mod M'], W = exp(-2πi/M).
// `fft_common.wgsl` is prepended (`half` is M).

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/(2M)), k < M
@group(0) @binding(2) var<storage, read> y: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> x: array<vec2<f32>>;

// exp(-2πi·e/M), e < M, from the table of exp(-2πik/(2M)).
fn w_m(e: u32) -> vec2<f32> {
    let d = 2u * e;
    if (d < params.half) {
        return twiddles[d];
    }
    return -twiddles[d - params.half];
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * params.row_stride;
    let m = params.half;
    if (idx >= params.n_records * m) {
        return;
    }
    let base = (idx / m) * m;
    let k = idx % m;
    let sub = m / 3u;
    let q = k % sub;
    let y0 = y[base + q];
    let y1 = y[base + sub + q];
    let y2 = y[base + 2u * sub + q];
    x[idx] = y0 + cmul(y1, w_m(k)) + cmul(y2, w_m((2u * k) % m));
}
