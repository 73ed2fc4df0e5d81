//! A `GpuSaved` built from the CPU forward's `CpuSaved`: lets the GPU backward (and the
//! conformance tests) run against the specification's forward, independent of the GPU one.

use anyhow::{Result, bail};

use super::buffers;
use super::context::GpuContext;
use super::layout::{GpuSaved, GpuSplat, GpuView};
use crate::camera::Camera;
use crate::raster::{CpuSaved, RenderSettings};
use crate::splat::Gaussians;

/// Uploads what the CPU forward of `gaussians` (with `features`, N*F, when rendered) saved,
/// in the GPU layout: splats scattered to scene order (culled ones radius 0), tile lists
/// mapped from splat indices to scene indices.
pub fn saved_from_cpu(
    ctx: &GpuContext,
    gaussians: &Gaussians<f32>,
    camera: &Camera,
    settings: &RenderSettings,
    features: Option<(&[f32], usize)>,
    saved: &CpuSaved<f32>,
) -> Result<GpuSaved> {
    let n = gaussians.len();
    let pixels = camera.width as usize * camera.height as usize;
    if saved.visible.len() != n || saved.splats.len() != saved.scene_ids.len() {
        bail!(
            "CPU forward state is for {} Gaussians ({} splats, {} scene ids), not the {n} given",
            saved.visible.len(),
            saved.splats.len(),
            saved.scene_ids.len()
        );
    }
    if saved.final_trans.len() != pixels || saved.last.len() != pixels {
        bail!("CPU forward state is for another image size than {}x{}", camera.width, camera.height);
    }
    if let Some((f, ch)) = features
        && f.len() != n * ch
    {
        bail!("features: {} values for {n} Gaussians x {ch} channels", f.len());
    }
    let channels = features.map_or(0, |(_, c)| c) as u32;
    let view = GpuView::new(camera, settings, saved.degree, gaussians.coeffs_per_channel() as u32, n as u32, channels);
    let mut splats = vec![GpuSplat::default(); n];
    for (s, &id) in saved.splats.iter().zip(&saved.scene_ids) {
        splats[id as usize] = GpuSplat::from(s);
    }
    let offsets: Vec<u32> = saved.bins.offsets.iter().map(|&o| o as u32).collect();
    if offsets.len() != view.tiles() + 1 {
        bail!("CPU forward state has {} tiles, the view {}", offsets.len().saturating_sub(1), view.tiles());
    }
    let ids: Vec<u32> = saved.bins.ids.iter().map(|&i| saved.scene_ids[i as usize]).collect();
    Ok(GpuSaved {
        view,
        splats: buffers::upload(ctx, "splats", &splats),
        tile_offsets: buffers::upload(ctx, "tile_offsets", &offsets),
        tile_ids: buffers::upload(ctx, "tile_ids", &ids),
        pair_count: ids.len(),
        final_trans: buffers::upload(ctx, "final_trans", &saved.final_trans),
        last: buffers::upload(ctx, "last", &saved.last),
        features: features.map(|(f, _)| buffers::upload(ctx, "features", f)),
    })
}
