// The envelope's first step: each demodulation band's bins, copied from the record's
// device-resident transform into a row of m points, conjugated and zero padded. The forward
// Stockham FFT of conj(x) is conj(IFFT(x)) (unnormalized, as rustfft's inverse), and the
// envelope only takes its magnitude, so `fft_pass` does the inverse transform unchanged.

struct Params {
    n_items: u32,
    m: u32,           // points per row
    row_stride: u32,  // invocations per grid row
    _pad: u32,
}

struct Item {
    src: u32,  // index of the band's first bin in `bins`
    len: u32,  // bins in the band (≤ m)
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> bins: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read> items: array<Item>;
@group(0) @binding(3) var<storage, read_write> dst: array<vec2<f32>>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * params.row_stride;
    if (idx >= params.n_items * params.m) {
        return;
    }
    let item = items[idx / params.m];
    let j = idx % params.m;
    var v = vec2<f32>(0.0, 0.0);
    if (j < item.len) {
        let b = bins[item.src + j];
        v = vec2<f32>(b.x, -b.y);
    }
    dst[idx] = v;
}
