// Front-to-back compositing, one workgroup per 16x16 tile and one invocation per pixel
// (raster/composite.rs's forward_tile_scalar in f32, the same operations in the same order).
// The tile's list is walked in batches of 256 splats that the workgroup first loads into
// workgroup memory together; the walk stops once every pixel of the tile is finished.
// Needs common.wgsl and exp_fast (the fastmath prelude, from raster/fastmath.rs) before it.

@group(0) @binding(0) var<uniform> view: View;
@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> tile_offsets: array<u32>;
@group(0) @binding(3) var<storage, read> tile_ids: array<u32>;
// N * F per-Gaussian features in scene order (a placeholder when feature_channels = 0).
@group(0) @binding(4) var<storage, read> features: array<f32>;
@group(0) @binding(5) var<storage, read_write> out_color: array<f32>;
@group(0) @binding(6) var<storage, read_write> out_alpha: array<f32>;
@group(0) @binding(7) var<storage, read_write> out_depth: array<f32>;
// h * w * F, zero on entry (accumulated in place: F varies, so it cannot live in registers).
@group(0) @binding(8) var<storage, read_write> out_features: array<f32>;
@group(0) @binding(9) var<storage, read_write> out_final_trans: array<f32>;
@group(0) @binding(10) var<storage, read_write> out_last: array<u32>;

const BATCH: u32 = 256u;

// One batch of splats: (mean x, mean y, opacity, depth), (conic a, b, c, colour r),
// (colour g, b), inclusive pixel box, scene index.
var<workgroup> batch_geom: array<vec4<f32>, 256>;
var<workgroup> batch_conic: array<vec4<f32>, 256>;
var<workgroup> batch_gb: array<vec2<f32>, 256>;
var<workgroup> batch_box: array<vec4<i32>, 256>;
var<workgroup> batch_id: array<u32, 256>;
// Pixels of the tile that are finished (saturated or outside the image).
var<workgroup> finished: atomic<u32>;
var<workgroup> finished_snapshot: u32;

@compute @workgroup_size(16, 16)
fn composite(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let tile = wid.x + wid.y * view.tiles_x;
    let px = wid.x * TILE_SIZE + lid.x;
    let py = wid.y * TILE_SIZE + lid.y;
    let inside = px < view.width && py < view.height;
    let start = tile_offsets[tile];
    let count = tile_offsets[tile + 1u] - start;
    if li == 0u {
        atomicStore(&finished, 0u);
    }
    workgroupBarrier();
    var done = !inside;
    if done {
        atomicAdd(&finished, 1u);
    }
    let fx = f32(px) + 0.5;
    let fy = f32(py) + 0.5;
    let pxi = i32(px);
    let pyi = i32(py);
    let channels = view.feature_channels;
    let pixel = py * view.width + px;
    var trans = 1.0;
    var color = vec3<f32>(0.0);
    var depth = 0.0;
    var last = 0u;
    for (var b = 0u; b < count; b += BATCH) {
        // Everyone is past the previous batch (its reads and its `finished` updates).
        workgroupBarrier();
        if li == 0u {
            finished_snapshot = atomicLoad(&finished);
        }
        if workgroupUniformLoad(&finished_snapshot) == TILE_SIZE * TILE_SIZE {
            break;
        }
        let j = b + li;
        if j < count {
            let id = tile_ids[start + j];
            let s = splats[id];
            batch_geom[li] = vec4<f32>(s.mean_x, s.mean_y, s.opacity, s.depth);
            batch_conic[li] = vec4<f32>(s.conic_a, s.conic_b, s.conic_c, s.color_r);
            batch_gb[li] = vec2<f32>(s.color_g, s.color_b);
            batch_box[li] = vec4<i32>(s.box_x0, s.box_x1, s.box_y0, s.box_y1);
            batch_id[li] = id;
        }
        workgroupBarrier();
        // Finished pixels still take part in the loads and barriers above.
        if !done {
            let in_batch = min(BATCH, count - b);
            for (var k = 0u; k < in_batch; k++) {
                // Outside the splat's box alpha < ALPHA_MIN: the CPU does not evaluate there either.
                let bx = batch_box[k];
                if pxi < bx.x || pxi > bx.y || pyi < bx.z || pyi > bx.w {
                    continue;
                }
                let geom = batch_geom[k];
                let conic = batch_conic[k];
                let dx = geom.x - fx;
                let dy = geom.y - fy;
                let power = -(0.5 * (conic.x * dx * dx + conic.z * dy * dy)) - conic.y * dx * dy;
                let raw = geom.z * exp_fast(max(power, -80.0));
                let alpha = min(raw, ALPHA_CAP);
                if !(power <= 0.0 && alpha >= ALPHA_MIN) {
                    continue;
                }
                let next = trans * (1.0 - alpha);
                if next < TRANSMITTANCE_MIN {
                    done = true;
                    atomicAdd(&finished, 1u);
                    break;
                }
                let w = alpha * trans;
                let gb = batch_gb[k];
                color = vec3<f32>(color.x + w * conic.w, color.y + w * gb.x, color.z + w * gb.y);
                depth = depth + w * geom.w;
                if channels > 0u {
                    let src = batch_id[k] * channels;
                    let dst = pixel * channels;
                    for (var c = 0u; c < channels; c++) {
                        out_features[dst + c] = out_features[dst + c] + w * features[src + c];
                    }
                }
                trans = next;
                last = b + k + 1u;
            }
        }
    }
    if inside {
        out_color[3u * pixel] = color.x + trans * view.bg_r;
        out_color[3u * pixel + 1u] = color.y + trans * view.bg_g;
        out_color[3u * pixel + 2u] = color.z + trans * view.bg_b;
        out_alpha[pixel] = 1.0 - trans;
        out_depth[pixel] = depth;
        out_final_trans[pixel] = trans;
        out_last[pixel] = last;
    }
}
