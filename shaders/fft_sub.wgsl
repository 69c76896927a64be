// One step of the batched half-length complex FFT (M points per record) in workgroup
// memory, by the four-step split M = N1·N2, j = N2·j1 + j2, k = k1 + N1·k2:
//   step A: for each j2, Y[k1·N2 + j2] = W_M^(j2·k1) · Σ_j1 z[N2·j1 + j2] W_N1^(j1·k1),
//           with the load fused in: z[j] = (x[2j] − mean, x[2j+1] − mean) · Hann, x f32 or
//           int16 ADC counts two to a word (x[2j] the low half), converted exactly here;
//   step B: for each k1, X[k1 + N1·k2] = Σ_j2 Y[k1·N2 + j2] W_N2^(j2·k2), natural order.
// (A record of M ≤ 2048 points is step A alone, with N2 = 1.) Each workgroup transforms
// `columns` sub-sequences of `len` = 2^log2_len points (columns · len = 2048 at most, the
// 16 KiB of workgroup memory WebGPU guarantees): loaded in bit-reversed order, its log2_len
// radix-2 stages done in place two at a time, written in natural order. Element i of column c of a
// record sits at c·in_col + i·in_elem, its output k at c·out_col + k·out_elem. Invocations
// walk the unit-stride side of each so that neighbours touch neighbouring addresses.

struct Params {
    n_records: u32,
    half: u32,         // M
    log2_len: u32,     // log2 of the sub-transform's length
    columns: u32,      // sub-transforms per workgroup
    n_cols: u32,       // sub-transforms per record (N2 in step A, N1 in step B)
    in_col: u32,
    in_elem: u32,
    out_col: u32,
    out_elem: u32,
    load: u32,         // step A's fused load from real samples: 1 f32, 2 packed int16
    twiddle: u32,      // 1: step A's W_M^(j2·k1)
    groups_x: u32,     // workgroups per grid row
}

@group(0) @binding(0) var<uniform> params: Params;
// Real samples (step A: f32 bits, or two int16 counts a word) or complex points as (re, im)
// pairs of f32 bits (step B).
@group(0) @binding(1) var<storage, read> src: array<u32>;
@group(0) @binding(2) var<storage, read> window: array<f32>;
@group(0) @binding(3) var<storage, read> means: array<f32>;
@group(0) @binding(4) var<storage, read> twiddles: array<vec2<f32>>; // exp(-2πik/n), k < M
@group(0) @binding(5) var<storage, read_write> dst: array<vec2<f32>>;

const POINTS: u32 = 2048u;
var<workgroup> work: array<vec2<f32>, 2048>;

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

// exp(-2πi·x/M), x < M, from the table of exp(-2πik/n), n = 2M.
fn w_m(x: u32) -> vec2<f32> {
    let e = 2u * x;
    if (e < params.half) {
        return twiddles[e];
    }
    return -twiddles[e - params.half];
}

// (column c in the workgroup, element i) of the workgroup's e-th point, unit-stride side
// fastest.
fn point_of(e: u32, col_stride: u32) -> vec2<u32> {
    let len = 1u << params.log2_len;
    if (col_stride == 1u) {
        return vec2<u32>(e % params.columns, e / params.columns);
    }
    return vec2<u32>(e / len, e % len);
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let group = wg.x + wg.y * params.groups_x;
    let len = 1u << params.log2_len;
    let points = params.columns * len;
    let n_cols = params.n_records * params.n_cols;

    for (var e = lid; e < points; e += 256u) {
        let at = point_of(e, params.in_col);
        let column = group * params.columns + at.x;
        var v = vec2<f32>(0.0, 0.0);
        if (column < n_cols) {
            let row = column / params.n_cols;
            let j = (column % params.n_cols) * params.in_col + at.y * params.in_elem;
            let s = 2u * (row * params.half + j);
            if (params.load == 2u) {
                let word = src[s / 2u];
                v = vec2<f32>(f32(bitcast<i32>(word << 16u) >> 16u), f32(bitcast<i32>(word) >> 16u));
            } else {
                v = vec2<f32>(bitcast<f32>(src[s]), bitcast<f32>(src[s + 1u]));
            }
            if (params.load != 0u) {
                let mean = means[row];
                v = (v - vec2<f32>(mean, mean)) * vec2<f32>(window[2u * j], window[2u * j + 1u]);
            }
        }
        work[at.x * len + (reverseBits(at.y) >> (32u - params.log2_len))] = v;
    }
    workgroupBarrier();

    // Decimation in time, in place, two radix-2 stages at a time (radix 2², one barrier per
    // pair): stages s and s + 1 of spans h = 2^(s−1) and 2h on the four points p, p + h,
    // p + 2h, p + 3h of a block of 4h, each product as the radix-2 stages take it.
    let n = 2u * params.half;
    var s = 1u;
    for (; s + 1u <= params.log2_len; s += 2u) {
        let h = 1u << (s - 1u);
        for (var b = lid; b < points / 4u; b += 256u) {
            let c = b >> (params.log2_len - 2u);
            let r = b & (len / 4u - 1u);
            let p = r & (h - 1u);
            let i0 = c * len + ((r >> (s - 1u)) << (s + 1u)) + p;
            // exp(-2πi·p/2h), exp(-2πi·p/4h), exp(-2πi·(p + h)/4h).
            let w2 = twiddles[p * (n >> s)];
            let w4 = twiddles[p * (n >> (s + 1u))];
            let w4h = twiddles[(p + h) * (n >> (s + 1u))];
            let x0 = work[i0];
            let t1 = cmul(work[i0 + h], w2);
            let x2 = work[i0 + 2u * h];
            let t3 = cmul(work[i0 + 3u * h], w2);
            let a = x0 + t1;
            let b1 = x0 - t1;
            let c2 = cmul(x2 + t3, w4);
            let d3 = cmul(x2 - t3, w4h);
            work[i0] = a + c2;
            work[i0 + 2u * h] = a - c2;
            work[i0 + h] = b1 + d3;
            work[i0 + 3u * h] = b1 - d3;
        }
        workgroupBarrier();
    }
    // An odd stage count ends with one radix-2 stage of span h = 2^(s−1).
    if (s == params.log2_len) {
        let h = 1u << (s - 1u);
        for (var b = lid; b < points / 2u; b += 256u) {
            let c = b >> (params.log2_len - 1u);
            let r = b & (len / 2u - 1u);
            let p = r & (h - 1u);
            let i0 = c * len + ((r >> (s - 1u)) << s) + p;
            // exp(-2πi·p/2h) = exp(-2πi·p·(n/2h)/n).
            let t = cmul(work[i0 + h], twiddles[p * (n >> s)]);
            let u = work[i0];
            work[i0] = u + t;
            work[i0 + h] = u - t;
        }
        workgroupBarrier();
    }

    for (var e = lid; e < points; e += 256u) {
        let at = point_of(e, params.out_col);
        let column = group * params.columns + at.x;
        if (column < n_cols) {
            let row = column / params.n_cols;
            let col = column % params.n_cols;
            var v = work[at.x * len + at.y];
            if (params.twiddle == 1u) {
                v = cmul(v, w_m(col * at.y));
            }
            dst[row * params.half + col * params.out_col + at.y * params.out_elem] = v;
        }
    }
}
