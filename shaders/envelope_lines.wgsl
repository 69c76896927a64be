// The envelope's lines, one invocation per (band, order): `comb::measure_line` at its fixed
// half-width of one bin (no kurtosis search at that width: the three bins about the order's
// bin), gated against the band's floor, the `floor_select` quantile of its envelope
// spectrum's magnitudes. A slot whose centre is 0 (an order the band cannot carry, or a
// band whose floor run is empty) and a band without energy give an absent line.

struct Params {
    n_slots: u32,
    n_orders: u32,
    row_stride: u32,   // invocations per grid row
    row: u32,          // magnitudes per band in `spectrum`
    floor_scale: f32,  // floor power per unit of quantile power
    floor_gate: f32,
    enbw: f32,
    _pad: u32,
}

struct Measure {
    magnitude: f32,
    limit: f32,
    half_width: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> spectrum: array<f32>;
@group(0) @binding(2) var<storage, read> selected: array<u32>;  // floor quantile, f32 bits
@group(0) @binding(3) var<storage, read> means: array<f32>;
@group(0) @binding(4) var<storage, read> centres: array<u32>;
@group(0) @binding(5) var<storage, read_write> measures: array<Measure>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let slot = gid.x + gid.y * params.row_stride;
    if (slot >= params.n_slots) {
        return;
    }
    let item = slot / params.n_orders;
    let c = centres[slot];
    let mean = means[item];
    var out = Measure(0.0, 0.0, 0u, 0u);
    // NaN and ±inf fail the first test.
    if (c != 0u && mean > 0.0 && mean < 3.0e38) {
        let q = bitcast<f32>(selected[item]);
        let noise = 3.0 * q * q * params.floor_scale;
        let at = item * params.row + c;
        let a = spectrum[at - 1u];
        let b = spectrum[at];
        let d = spectrum[at + 1u];
        let power = a * a + b * b + d * d;
        out.limit = sqrt((params.floor_gate - 1.0) * noise / params.enbw);
        if (power > params.floor_gate * noise) {
            out.magnitude = sqrt((power - noise) / params.enbw);
        }
        out.half_width = 1u;
    }
    measures[slot] = out;
}
