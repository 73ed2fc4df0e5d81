//! Tile binning on the device, the CPU's sort-once design (raster/bin.rs): splats are
//! radix-sorted front to back on their depth bits (stable, so equal depths keep scene
//! order: the CPU's tie rule), each splat then writes one (tile, scene index) pair per tile
//! of its rectangle at the exclusive scan of the counts, and one stable sort on the tile id
//! groups the pairs by tile with each tile's list still front to back.

use anyhow::{Result, bail};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::project::Projected;
use super::scan::Scanner;
use super::sort::RadixSorter;

const SOURCE: &str = include_str!("../../../../shaders/bin.wgsl");
const WORKGROUP: u32 = 256;

/// Per-tile lists: tile t's scene indices are `ids[offsets[t]..offsets[t + 1]]`.
pub struct TileLists {
    /// tiles + 1 u32.
    pub offsets: wgpu::Buffer,
    /// `pair_count` u32 scene indices.
    pub ids: wgpu::Buffer,
    pub pair_count: usize,
}

/// The binning kernels and the sorts they use, compiled once.
pub struct Binner {
    pair_counts: Kernel,
    emit: Kernel,
    offsets: Kernel,
    pub sorter: RadixSorter,
    pub scanner: Scanner,
}

impl Binner {
    pub fn new(ctx: &GpuContext) -> Result<Binner> {
        let module = buffers::shader(ctx, "bin.wgsl", SOURCE)?;
        Ok(Binner {
            pair_counts: Kernel::new(ctx, &module, "pair_counts"),
            emit: Kernel::new(ctx, &module, "emit_pairs"),
            offsets: Kernel::new(ctx, &module, "tile_offsets"),
            sorter: RadixSorter::new(ctx)?,
            scanner: Scanner::new(ctx)?,
        })
    }

    /// First half, up to the point where the host must learn the number of pairs: sorts
    /// `p.depth_keys` / `p.scene_ids` front to back and returns the N + 1 exclusive scan of
    /// the per-splat tile counts in that order (entry N = the number of pairs).
    pub fn record_counts(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        p: &Projected,
        n: u32,
    ) -> Result<wgpu::Buffer> {
        self.sorter.record(ctx, encoder, &p.depth_keys, &p.scene_ids, n, 32)?;
        let counts = buffers::zeros(ctx, "pair offsets", (n as u64 + 1) * 4);
        let params = buffers::uniform(ctx, "bin params", &[n, 0, 0, 0]);
        self.pair_counts.dispatch(
            ctx,
            encoder,
            &[&params, &p.scene_ids, &counts, &p.rects],
            buffers::groups_1d(n as usize, WORKGROUP),
        );
        self.scanner.record(ctx, encoder, &counts, n + 1);
        Ok(counts)
    }

    /// Second half: writes the `pairs` (tile, scene index) pairs, sorts them by tile and
    /// finds each tile's range.
    #[allow(clippy::too_many_arguments)]
    pub fn record_lists(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        p: &Projected,
        offsets: &wgpu::Buffer,
        n: u32,
        pairs: u32,
        tiles_x: u32,
        tiles: u32,
    ) -> Result<TileLists> {
        if tiles == 0 {
            bail!("binning: an image without tiles");
        }
        let pair_tiles = buffers::zeros(ctx, "pair tiles", pairs as u64 * 4);
        let pair_ids = buffers::zeros(ctx, "tile ids", pairs as u64 * 4);
        let params = buffers::uniform(ctx, "bin params", &[n, tiles_x, tiles, 0]);
        self.emit.dispatch(
            ctx,
            encoder,
            &[&params, &p.scene_ids, offsets, &p.rects, &pair_tiles, &pair_ids],
            buffers::groups_1d(n as usize, WORKGROUP),
        );
        // Tile ids are below `tiles`: sort on just the bits that can differ.
        let tile_bits = (32 - (tiles - 1).leading_zeros()).max(1);
        self.sorter.record(ctx, encoder, &pair_tiles, &pair_ids, pairs, tile_bits)?;
        let tile_offsets = buffers::zeros(ctx, "tile offsets", (tiles as u64 + 1) * 4);
        let params = buffers::uniform(ctx, "bin params", &[pairs, tiles_x, tiles, 0]);
        self.offsets.dispatch(
            ctx,
            encoder,
            &[&params, &pair_tiles, &tile_offsets],
            buffers::groups_1d(pairs as usize, WORKGROUP),
        );
        Ok(TileLists { offsets: tile_offsets, ids: pair_ids, pair_count: pairs as usize })
    }
}
