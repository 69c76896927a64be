// The envelope itself, one workgroup per band: |z| of the band's analytic signal (w·|a|, the
// record's Hann window already in it), its mean M = Σ|z| / (m/2) (Σ w over m points is m/2),
// and the mean-free windowed envelope relative to the mean, |z|/M − w, as m real points for
// the real FFT that follows (`fft_pass` reads them as m/2 complex pairs). The CPU removes
// M·w and divides the spectrum by M; the order of the two only moves f32 rounding.

struct Params {
    n_items: u32,
    m: u32,
    groups_x: u32,  // workgroups per grid row
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> z: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read> window: array<f32>;  // periodic Hann of length m
@group(0) @binding(3) var<storage, read_write> means: array<f32>;
@group(0) @binding(4) var<storage, read_write> envelope: array<f32>;

var<workgroup> partial: array<f32, 256>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let item = wg.x + wg.y * params.groups_x;
    if (item >= params.n_items) {
        return;
    }
    let base = item * params.m;
    var sum = 0.0;
    for (var k = lid; k < params.m; k += 256u) {
        sum += length(z[base + k]);
    }
    partial[lid] = sum;
    workgroupBarrier();
    for (var width = 128u; width > 0u; width >>= 1u) {
        if (lid < width) {
            partial[lid] += partial[lid + width];
        }
        workgroupBarrier();
    }
    let mean = partial[0] / f32(params.m / 2u);
    if (lid == 0u) {
        means[item] = mean;
    }
    // A band without energy has no envelope: its lines are absent (`envelope_lines`).
    var inverse = 0.0;
    if (mean > 0.0) {
        inverse = 1.0 / mean;
    }
    for (var k = lid; k < params.m; k += 256u) {
        envelope[base + k] = length(z[base + k]) * inverse - window[k];
    }
}
