// Tile binning between the two sorts (see nodes/src/raster/gpu/forward.rs):
// - `pair_counts`: per splat in depth order, how many tiles its rectangle covers;
// - `emit_pairs`: after the exclusive scan of those counts, each splat writes one
//   (tile id, scene index) pair per tile, rows then columns, at its scanned offset;
// - `tile_offsets`: after the stable sort by tile id, tile t's pairs start at offsets[t]
//   (offsets[tiles] = number of pairs).
// Needs common.wgsl before it.

struct BinParams {
    // Splats (pair_counts, emit_pairs) or pairs (tile_offsets).
    n: u32,
    tiles_x: u32,
    tiles: u32,
    _p0: u32,
}

// Bindings are shared by the three kernels (each uses the first 3, 4 or 6), so binding 1
// and 2 serve two roles.
@group(0) @binding(0) var<uniform> params: BinParams;
// pair_counts, emit_pairs: scene indices in depth order. tile_offsets: sorted pair tiles.
@group(0) @binding(1) var<storage, read> order: array<u32>;
// pair_counts: counts out; emit_pairs: their exclusive scan; tile_offsets: offsets out.
@group(0) @binding(2) var<storage, read_write> counts: array<u32>;
@group(0) @binding(3) var<storage, read> rects: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read_write> pair_tiles: array<u32>;
@group(0) @binding(5) var<storage, read_write> pair_ids: array<u32>;

const WG: u32 = 256u;

fn area(r: vec4<u32>) -> u32 {
    return (r.y - r.x) * (r.w - r.z);
}

@compute @workgroup_size(256)
fn pair_counts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * WG;
    if k < params.n {
        counts[k] = area(rects[order[k]]);
    }
}

@compute @workgroup_size(256)
fn emit_pairs(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * WG;
    if k >= params.n {
        return;
    }
    let id = order[k];
    let r = rects[id];
    var at = counts[k];
    for (var ty = r.z; ty < r.w; ty++) {
        for (var tx = r.x; tx < r.y; tx++) {
            pair_tiles[at] = ty * params.tiles_x + tx;
            pair_ids[at] = id;
            at++;
        }
    }
}

// Pair k fills the offsets of the tiles from the previous pair's tile (exclusive) up to its
// own; the last pair also fills those after it. Every entry is written by exactly one pair.
@compute @workgroup_size(256)
fn tile_offsets(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * WG;
    if k >= params.n {
        return;
    }
    let tile = order[k];
    var first = 0u;
    if k > 0u {
        first = order[k - 1u] + 1u;
    }
    for (var t = first; t <= tile; t++) {
        counts[t] = k;
    }
    if k == params.n - 1u {
        for (var t = tile + 1u; t <= params.tiles; t++) {
            counts[t] = params.n;
        }
    }
}
