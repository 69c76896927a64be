// Noise floors without a host sort: the k-th smallest of a strided run of magnitudes, one
// workgroup per (record, region), by an exact radix select on the f32 bits (magnitudes are
// ≥ 0, so their bits order as u32): four passes of a 256-bucket histogram in workgroup
// memory, each fixing eight more bits of the answer. The host squares the answer for the
// quantile of power (squaring keeps the order).

struct Params {
    n_items: u32,
    groups_x: u32,    // workgroups per grid row
    _pad0: u32,
    _pad1: u32,
}

struct Item {
    base: u32,   // index of the run's first magnitude
    count: u32,  // elements in the run
    step: u32,   // stride between them
    rank: u32,   // k, 0-based
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> magnitude: array<f32>;
@group(0) @binding(2) var<storage, read> items: array<Item>;
@group(0) @binding(3) var<storage, read_write> selected: array<u32>;

var<workgroup> histogram: array<atomic<u32>, 256>;
var<workgroup> prefix: u32;
var<workgroup> rank: u32;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let item_index = wg.x + wg.y * params.groups_x;
    if (item_index >= params.n_items) {
        return;
    }
    let item = items[item_index];
    if (lid == 0u) {
        prefix = 0u;
        rank = item.rank;
    }
    for (var round = 0u; round < 4u; round++) {
        let shift = 24u - 8u * round;
        atomicStore(&histogram[lid], 0u);
        workgroupBarrier();
        let want = prefix;
        for (var i = lid; i < item.count; i += 256u) {
            let v = bitcast<u32>(magnitude[item.base + i * item.step]);
            // Bits above this pass's byte must match the prefix found so far.
            if (round == 0u || (v >> (shift + 8u)) == (want >> (shift + 8u))) {
                atomicAdd(&histogram[(v >> shift) & 255u], 1u);
            }
        }
        workgroupBarrier();
        if (lid == 0u) {
            var below = 0u;
            for (var b = 0u; b < 256u; b++) {
                let c = atomicLoad(&histogram[b]);
                if (rank < below + c) {
                    prefix = prefix | (b << shift);
                    rank = rank - below;
                    break;
                }
                below += c;
            }
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        selected[item_index] = prefix;
    }
}
