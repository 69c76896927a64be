// First radix-2 Stockham pass of the half-length complex FFT of a batch of real records,
// with the load fused in: z[j] = (x[2j] - mean, x[2j+1] - mean) · Hann, one record per row
// of `samples`. One invocation per butterfly (j < M/2 of each record, M = n/2):
// y[2j] = a + b, y[2j+1] = (a - b)·W^j, a = z[j], b = z[j + M/2], W = exp(-2πi/M).
// The window and the mean are the CPU's own (window from the host, mean removed in f32).

struct Params {
    n_records: u32,
    half: u32,        // M = n/2 complex points per record
    stage: u32,       // always 0 here
    row_stride: u32,  // invocations per grid row
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> samples: array<f32>;
@group(0) @binding(2) var<storage, read> window: array<f32>;
@group(0) @binding(3) var<storage, read> means: array<f32>;
@group(0) @binding(4) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/n), k < M
@group(0) @binding(5) var<storage, read_write> dst: array<vec2<f32>>;

fn load(row: u32, j: u32, mean: f32) -> vec2<f32> {
    let s = row * 2u * params.half + 2u * j;
    return vec2<f32>(
        (samples[s] - mean) * window[2u * j],
        (samples[s + 1u] - mean) * window[2u * j + 1u],
    );
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let idx = gid.x + gid.y * params.row_stride;
    let quarter = params.half / 2u;
    if (idx >= params.n_records * quarter) {
        return;
    }
    let row = idx / quarter;
    let j = idx % quarter;
    let mean = means[row];
    let a = load(row, j, mean);
    let b = load(row, j + quarter, mean);
    let d = a - b;
    let w = twiddles[2u * j];
    let base = row * params.half;
    dst[base + 2u * j] = a + b;
    dst[base + 2u * j + 1u] = vec2<f32>(d.x * w.x - d.y * w.y, d.x * w.y + d.y * w.x);
}
