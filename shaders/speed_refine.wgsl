// The speed refinement and the smear test of each record, on its magnitude row, one
// workgroup per record (the CPU's `refine_carrier_hz` and `line_is_smeared`):
// - the coarse search: over scales 1 + i·step, |i| ≤ n_steps, the score Σ ln max(|V|, floor)
//   of the strongest lines (|V| linearly interpolated; the floor is the least of the
//   record's region floors, from `floor_select`'s k-th magnitudes); the best i (the last of
//   equal scores, as the CPU's `max_by`);
// - at that scale, each reference line's peak within ±2 bins of its rounded bin: its bin k
//   and the magnitudes at k − 1, k, k + 1 (the host interpolates and weighs them in f64);
// - the smear test's energies: per reference line the largest bin within its window, then
//   Σ|V|² over its ±2-bin lobe and its ±8-bin window, summed over the lines.
// A line's bin at step i is b0 + i·d, with b0 = whole + frac and d = d_hi + d_lo, where the
// host keeps few enough bits in d_hi that i·d_hi is exact in f32: the fraction of the bin
// then holds ~1e-7 bins, not the ~0.03 bins that f32 has at bin 2^20.

struct Params {
    n_records: u32,
    groups_x: u32,     // workgroups per grid row
    n_lines: u32,      // reference lines L
    n_strong: u32,     // scoring lines S, after the L reference lines of each record
    n_regions: u32,    // floors per record
    floor_scale: f32,  // a region's floor amplitude is its k-th magnitude times this
    floor_min: f32,    // the least floor (the CPU's SCORE_FLOOR_MIN)
    _pad: u32,
}

struct Record {
    base: u32,     // index of the row's first magnitude
    len: u32,      // magnitudes in the row (top + 1)
    n_steps: u32,
    _pad: u32,
}

struct Line {
    whole: i32,    // floor(b0)
    frac: f32,     // b0 - floor(b0)
    d_hi: f32,
    d_lo: f32,
    smear_lo: i32, // the smear test's window (reference lines only), inclusive
    smear_hi: i32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> magnitude: array<f32>;
@group(0) @binding(2) var<storage, read> records: array<Record>;
@group(0) @binding(3) var<storage, read> lines: array<Line>;
// Per record 4 + 4·L words: best i (i32), lobe and window energies (f32), 0; then per
// reference line its peak bin (u32, 0xffffffff for none) and the three magnitudes.
@group(0) @binding(4) var<storage, read_write> speeds: array<u32>;
// Per record n_regions k-th magnitudes (`floor_select`'s output).
@group(0) @binding(5) var<storage, read> floors: array<f32>;

var<workgroup> best_score: array<f32, 256>;
var<workgroup> best_index: array<i32, 256>;

const NONE: u32 = 0xffffffffu;

// (bin, fraction) of a line at step i.
fn position(line: Line, i: i32) -> vec2<f32> {
    let fi = f32(i);
    let x = fi * line.d_hi;
    let whole = floor(x);
    let f = line.frac + (x - whole) + fi * line.d_lo;
    let up = floor(f);
    return vec2<f32>(f32(line.whole) + whole + up, f - up);
}

fn mag(r: Record, k: i32) -> f32 {
    if (k < 0 || u32(k) >= r.len) {
        return 0.0;
    }
    return magnitude[r.base + u32(k)];
}

// The CPU's `magnitude_at`: 0 below bin 0 and from the last bin on.
fn magnitude_at(r: Record, p: vec2<f32>) -> f32 {
    let k = i32(p.x);
    if (k < 0 || u32(k) + 1u >= r.len) {
        return 0.0;
    }
    let a = magnitude[r.base + u32(k)];
    let b = magnitude[r.base + u32(k) + 1u];
    return a * (1.0 - p.y) + b * p.y;
}

// Whether (s, i) beats (best_s, best_i): a larger value, or an equal one further on.
fn beats(s: f32, i: i32, best_s: f32, best_i: i32) -> bool {
    return s > best_s || (s == best_s && i > best_i);
}

// The workgroup's best (value, index) of each invocation's own; every invocation gets it.
fn reduce(lid: u32, s: f32, i: i32) -> i32 {
    best_score[lid] = s;
    best_index[lid] = i;
    workgroupBarrier();
    for (var width = 128u; width > 0u; width = width / 2u) {
        if (lid < width) {
            let os = best_score[lid + width];
            let oi = best_index[lid + width];
            if (beats(os, oi, best_score[lid], best_index[lid])) {
                best_score[lid] = os;
                best_index[lid] = oi;
            }
        }
        workgroupBarrier();
    }
    let out = best_index[0];
    workgroupBarrier();
    return out;
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let row = wg.x + wg.y * params.groups_x;
    // Uniform per workgroup: the barriers below stay in uniform control flow.
    if (row >= params.n_records) {
        return;
    }
    let r = records[row];
    let first = row * (params.n_lines + params.n_strong);
    let out = row * (4u + 4u * params.n_lines);
    let n_steps = i32(r.n_steps);

    // The coarse search.
    var floor = 3.0e38;
    for (var k = 0u; k < params.n_regions; k++) {
        floor = min(floor, floors[row * params.n_regions + k] * params.floor_scale);
    }
    // No region (the CPU's floor is then infinite) or a tiny floor: the least one.
    if (floor >= 3.0e38) {
        floor = params.floor_min;
    }
    floor = max(floor, params.floor_min);
    var s_best = -3.0e38;
    var i_best = -n_steps - 1;
    for (var i = -n_steps + i32(lid); i <= n_steps; i += 256) {
        var score = 0.0;
        for (var l = 0u; l < params.n_strong; l++) {
            let line = lines[first + params.n_lines + l];
            score += log(max(magnitude_at(r, position(line, i)), floor));
        }
        if (beats(score, i, s_best, i_best)) {
            s_best = score;
            i_best = i;
        }
    }
    let found = reduce(lid, s_best, i_best);

    // Each reference line's peak near its bin at the best scale.
    if (lid < params.n_lines) {
        let p = position(lines[first + lid], found);
        // round() of a positive bin: half away from zero.
        let centre = i32(p.x) + select(0, 1, p.y >= 0.5);
        let lo = max(centre - 2, 1);
        let hi = min(centre + 2, i32(r.len) - 2);
        var k = NONE;
        if (lo <= hi) {
            var kb = lo;
            for (var j = lo + 1; j <= hi; j++) {
                if (mag(r, j) >= mag(r, kb)) {
                    kb = j;
                }
            }
            k = u32(kb);
            speeds[out + 4u + 4u * lid + 1u] = bitcast<u32>(mag(r, kb - 1));
            speeds[out + 4u + 4u * lid + 2u] = bitcast<u32>(mag(r, kb));
            speeds[out + 4u + 4u * lid + 3u] = bitcast<u32>(mag(r, kb + 1));
        }
        speeds[out + 4u + 4u * lid] = k;
    }

    // The smear test: the largest bin of each line's window (the last of equals), its energies.
    var lobes = 0.0;
    var windows = 0.0;
    for (var l = 0u; l < params.n_lines; l++) {
        let line = lines[first + l];
        var m_best = -1.0;
        var k_best = line.smear_lo - 1;
        for (var k = line.smear_lo + i32(lid); k <= line.smear_hi; k += 256) {
            let m = mag(r, k);
            if (beats(m, k, m_best, k_best)) {
                m_best = m;
                k_best = k;
            }
        }
        let k = reduce(lid, m_best, k_best);
        if (lid == 0u && k >= line.smear_lo) {
            for (var j = -8; j <= 8; j++) {
                let m = mag(r, k + j);
                windows += m * m;
                if (abs(j) <= 2) {
                    lobes += m * m;
                }
            }
        }
    }
    if (lid == 0u) {
        speeds[out] = bitcast<u32>(found);
        speeds[out + 1u] = bitcast<u32>(lobes);
        speeds[out + 2u] = bitcast<u32>(windows);
        speeds[out + 3u] = 0u;
    }
}
