// First radix-2 Stockham pass of the half-length complex FFT of a batch of real records,
// with the load fused in: z[j] = (x[2j] - mean, x[2j+1] - mean) · Hann, one record per row
// of `samples`. One invocation per butterfly (j < M/2 of each record, M = n/2):
// y[2j] = a + b, y[2j+1] = (a - b)·W^j, a = z[j], b = z[j + M/2], W = exp(-2πi/M).
// The window and the mean are the CPU's own (window from the host, mean removed in f32).
// The samples are f32, or (`params.stage` = 1) int16 ADC counts two to a word, sample 2j in
// the low half, converted here (exactly: a count is an f32 integer). `fft_common.wgsl` is
// prepended.

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> samples: array<u32>;
@group(0) @binding(2) var<storage, read> window: array<f32>;
@group(0) @binding(3) var<storage, read> means: array<f32>;
@group(0) @binding(4) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/n), k < M
@group(0) @binding(5) var<storage, read_write> dst: array<vec2<f32>>;

// Samples 2j and 2j + 1 of a row.
fn pair(row: u32, j: u32) -> vec2<f32> {
    if (params.stage == 1u) {
        let word = samples[row * params.half + j];
        return vec2<f32>(f32(bitcast<i32>(word << 16u) >> 16u), f32(bitcast<i32>(word) >> 16u));
    }
    let s = row * 2u * params.half + 2u * j;
    return vec2<f32>(bitcast<f32>(samples[s]), bitcast<f32>(samples[s + 1u]));
}

fn load(row: u32, j: u32, mean: f32) -> vec2<f32> {
    return (pair(row, j) - vec2<f32>(mean, mean))
        * vec2<f32>(window[2u * j], window[2u * j + 1u]);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let at = butterfly_of(gid.x + gid.y * params.row_stride);
    let row = at.x;
    let j = at.y;
    if (row == 0xffffffffu) {
        return;
    }
    let mean = means[row];
    let a = load(row, j, mean);
    let b = load(row, j + params.half / 2u, mean);
    let base = row * params.half;
    dst[base + 2u * j] = a + b;
    dst[base + 2u * j + 1u] = cmul(a - b, twiddles[2u * j]);
}
