// Shared by the FFT kernels (`fft_load`, `fft_pass`, `fft_post`), prepended to each: their
// uniforms, the butterfly's complex product and the invocation's (record, butterfly).

struct Params {
    n_records: u32,
    half: u32,        // M = n/2 complex points per record
    stage: u32,       // t, for `fft_pass`
    row_stride: u32,  // invocations per grid row
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// (record, butterfly j < M/2) of a flat invocation index, or none past the last record.
fn butterfly_of(idx: u32) -> vec2<u32> {
    let quarter = params.half / 2u;
    if (idx >= params.n_records * quarter) {
        return vec2<u32>(0xffffffffu, 0u);
    }
    return vec2<u32>(idx / quarter, idx % quarter);
}

