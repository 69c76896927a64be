// The real FFT's post-twiddle: bins X[0..=M] of each record (n = 2M real samples) from the
// half-length complex FFT Z of z[j] = x[2j] + i·x[2j+1]:
// X[k] = E + W^k·O, E = (Z[k] + conj Z[M-k]) / 2, O = -i·(Z[k] - conj Z[M-k]) / 2,
// W = exp(-2πi/n), indices mod M. Unscaled, as realfft's forward transform.
// `fft_common.wgsl` is prepended.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/n), k < M
@group(0) @binding(2) var<storage, read> z: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> bins: array<vec2<f32>>; // rows of M + 1

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * params.row_stride;
    let m = params.half;
    if (idx >= params.n_records * (m + 1u)) {
        return;
    }
    let row = idx / (m + 1u);
    let k = idx % (m + 1u);
    let zk = z[row * m + (k % m)];
    let zr = z[row * m + ((m - k) % m)];
    let zc = vec2<f32>(zr.x, -zr.y);
    let e = 0.5 * (zk + zc);
    let d = 0.5 * (zk - zc);
    let o = vec2<f32>(d.y, -d.x);
    var w = vec2<f32>(-1.0, 0.0);
    if (k < m) {
        w = twiddles[k];
    }
    bins[idx] = e + cmul(o, w);
}
