// Comb filter band search (paper step 2), one invocation per (record, band): grow the band's
// half-width from the minimum while the kurtosis of |V| inside it has not turned, then gate the
// band's power against the noise floor and extract the line amplitude. Mirrors
// `comb::measure_line` on the CPU.
//
// Moments are accumulated with the online (Welford/Pébay) update of the centred sums M2, M3,
// M4, which stays accurate in f32 where raw power sums cancel. The values are divided by the
// centre's first (the kurtosis does not depend on scale, and the power is scaled back), so that
// |V|⁴ neither underflows nor overflows f32 for records in metres or in micro-units.

struct Params {
    n_items: u32,
    row_stride: u32,
    floor_gate: f32,
    kurtosis_rise: f32,
    enbw: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct Band {
    centre: u32,          // index of the band centre in `values`
    min_half_width: u32,
    max_half_width: u32,  // already clamped to the data around the centre
    floor_power: f32,     // noise power per bin
}

struct Measure {
    magnitude: f32,
    limit: f32,
    half_width: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> values: array<f32>;
@group(0) @binding(2) var<storage, read> bands: array<Band>;
@group(0) @binding(3) var<storage, read_write> measures: array<Measure>;

struct Moments {
    n: f32,
    mean: f32,
    m2: f32,
    m3: f32,
    m4: f32,
}

fn push(m: Moments, x: f32) -> Moments {
    var r = m;
    let n1 = m.n;
    r.n = n1 + 1.0;
    let delta = x - m.mean;
    let delta_n = delta / r.n;
    let delta_n2 = delta_n * delta_n;
    let term1 = delta * delta_n * n1;
    r.mean = m.mean + delta_n;
    r.m4 = m.m4 + term1 * delta_n2 * (r.n * r.n - 3.0 * r.n + 3.0) + 6.0 * delta_n2 * m.m2
        - 4.0 * delta_n * m.m3;
    r.m3 = m.m3 + term1 * delta_n * (r.n - 2.0) - 3.0 * delta_n * m.m2;
    r.m2 = m.m2 + term1;
    return r;
}

fn kurtosis(m: Moments) -> f32 {
    // Same convention as the CPU: a flat band has kurtosis 1.
    if (m.m2 <= 1e-30 * max(m.mean * m.mean * m.n, 1e-30)) {
        return 1.0;
    }
    return m.n * m.m4 / (m.m2 * m.m2);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let item = gid.y * params.row_stride + gid.x;
    if (item >= params.n_items) {
        return;
    }
    let band = bands[item];
    let c = band.centre;
    let hmax = band.max_half_width;
    let hmin = min(band.min_half_width, hmax);

    // The unit of the band: its centre's value (1 for an empty centre).
    let unit = select(1.0, values[c], values[c] > 0.0);
    let inv = 1.0 / unit;
    var m = Moments(0.0, 0.0, 0.0, 0.0, 0.0);
    var power = 0.0;
    let v0 = values[c] * inv;
    m = push(m, v0);
    power = v0 * v0;
    for (var h = 1u; h <= hmin; h = h + 1u) {
        let a = values[c - h] * inv;
        let b = values[c + h] * inv;
        m = push(push(m, a), b);
        power = power + a * a + b * b;
    }
    var best_h = hmin;
    var best_k = kurtosis(m);
    var best_power = power;
    var h = hmin;
    loop {
        if (h >= hmax) {
            break;
        }
        h = h + 1u;
        let a = values[c - h] * inv;
        let b = values[c + h] * inv;
        m = push(push(m, a), b);
        power = power + a * a + b * b;
        let k = kurtosis(m);
        if (k < best_k) {
            best_h = h;
            best_k = k;
            best_power = power;
        } else if (k > best_k * (1.0 + params.kurtosis_rise)) {
            break;
        }
    }

    // In band units: the noise power over the band, (floor / unit)·bins.
    let bins = f32(2u * best_h + 1u);
    let noise = bins * (band.floor_power * inv) * inv;
    var out: Measure;
    out.limit = sqrt((params.floor_gate - 1.0) * noise / params.enbw) * unit;
    if (best_power > params.floor_gate * noise) {
        out.magnitude = sqrt((best_power - noise) / params.enbw) * unit;
    } else {
        out.magnitude = 0.0;
    }
    out.half_width = best_h;
    out._pad = 0u;
    measures[item] = out;
}
