// ALR (paper eq 6), one invocation per (record, hypothesis): the mean absolute log ratio of
// the record's comb line magnitudes to the baseline's. Mirrors `indicator::alr` on the CPU:
// a line at the floor in both is left out; at the floor in one, it contributes the smallest
// change consistent with the higher of the two detection limits.

struct Params {
    n_records: u32,
    n_lines: u32,
    row_stride: u32,
    _pad: u32,
    starts: vec4<u32>,  // first line of ring, sun, planet
    ends: vec4<u32>,    // one past the last
}

struct Measure {
    magnitude: f32,
    limit: f32,
    half_width: u32,
    _pad: u32,
}

struct Alr {
    value: f32,
    lines: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> measures: array<Measure>;
@group(0) @binding(2) var<storage, read> baseline: array<Measure>;
@group(0) @binding(3) var<storage, read_write> alrs: array<Alr>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.y * params.row_stride + gid.x;
    if (item >= params.n_records * 3u) {
        return;
    }
    let record = item / 3u;
    let fault = item % 3u;
    let base = record * params.n_lines;
    var sum = 0.0;
    var n = 0u;
    for (var i = params.starts[fault]; i < params.ends[fault]; i = i + 1u) {
        let a = measures[base + i];
        let b = baseline[i];
        let a_on = a.magnitude > 0.0;
        let b_on = b.magnitude > 0.0;
        if (!a_on && !b_on) {
            continue;
        }
        var term = 0.0;
        if (a_on && b_on) {
            term = abs(log(a.magnitude / b.magnitude));
        } else if (a_on) {
            term = max(log(a.magnitude / max(a.limit, b.limit)), 0.0);
        } else {
            term = max(log(b.magnitude / max(b.limit, a.limit)), 0.0);
        }
        sum = sum + term;
        n = n + 1u;
    }
    var out: Alr;
    out.lines = n;
    if (n == 0u) {
        out.value = 0.0;
    } else {
        out.value = sum / f32(n);
    }
    alrs[item] = out;
}
