// The amplitude spectrum |X[k]|·scale of each record up to bin `top` (inclusive), scaled as
// the CPU's `Spectrum::from_bins`; and per record whether any bin is non-zero (a constant
// record has none).

struct Params {
    n_records: u32,
    bins_row: u32,    // M + 1 bins per record in `bins`
    len: u32,         // top + 1 magnitudes per record
    row_stride: u32,  // invocations per grid row
    scale: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> bins: array<vec2<f32>>;
@group(0) @binding(2) var<storage, read_write> magnitude: array<f32>;
@group(0) @binding(3) var<storage, read_write> nonzero: array<atomic<u32>>;

var<workgroup> any_nonzero: atomic<u32>;

@compute @workgroup_size(256)
fn main(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let idx = gid.x + gid.y * params.row_stride;
    let inside = idx < params.n_records * params.len;
    let row = idx / params.len;
    if (inside) {
        let b = bins[row * params.bins_row + idx % params.len];
        let m = sqrt(b.x * b.x + b.y * b.y) * params.scale;
        magnitude[idx] = m;
        if (m != 0.0) {
            atomicOr(&any_nonzero, 1u << (row % 32u));
        }
    }
    workgroupBarrier();
    // A workgroup spans few records (rows of ≥ 64 bins, the host sees to it): the first
    // invocation of each record's run raises that record's flag from the shared bits.
    if (inside && (lid == 0u || idx % params.len == 0u)) {
        let flags = atomicLoad(&any_nonzero);
        if ((flags & (1u << (row % 32u))) != 0u) {
            atomicOr(&nonzero[row], 1u);
        }
    }
}
