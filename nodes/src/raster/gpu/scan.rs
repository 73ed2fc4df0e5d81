//! Exclusive prefix sums of u32 buffers on the device (tile-pair offsets, radix-sort
//! histograms): blocks of 1024 values scanned per workgroup, their totals scanned the
//! same way, recursively, and added back. Integer work only, so every run gives the same
//! values. Sums saturate at u32::MAX instead of wrapping (see shaders/scan.wgsl).

use anyhow::Result;

use super::buffers::{self, Kernel};
use super::context::GpuContext;

const SOURCE: &str = include_str!("../../../../shaders/scan.wgsl");
/// Values per `scan_blocks` workgroup (BLOCK in scan.wgsl).
pub const BLOCK: u32 = 1024;

/// The two scan kernels, compiled once.
pub struct Scanner {
    blocks: Kernel,
    add: Kernel,
}

impl Scanner {
    pub fn new(ctx: &GpuContext) -> Result<Scanner> {
        let module = buffers::shader(ctx, "scan.wgsl", SOURCE)?;
        Ok(Scanner {
            blocks: Kernel::new(ctx, &module, "scan_blocks"),
            add: Kernel::new(ctx, &module, "add_block_offsets"),
        })
    }

    /// Records, into `encoder`, an in-place exclusive scan of the first `n` u32 of `data`
    /// (afterwards `data[i]` = sum of the old `data[..i]`). Temporary buffers live until
    /// the encoder's work is done (wgpu keeps them alive).
    pub fn record(&self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, data: &wgpu::Buffer, n: u32) {
        if n == 0 {
            return;
        }
        let blocks = n.div_ceil(BLOCK);
        let params = buffers::uniform(ctx, "scan params", &[n, 0, 0, 0]);
        let sums = buffers::zeros(ctx, "scan block sums", blocks as u64 * 4);
        self.blocks.dispatch(ctx, encoder, &[&params, data, &sums], buffers::groups_1d(n as usize, BLOCK));
        if blocks > 1 {
            // One block is already a complete scan; several need their offsets.
            self.record(ctx, encoder, &sums, blocks);
            self.add.dispatch(ctx, encoder, &[&params, data, &sums], buffers::groups_1d(n as usize, 256));
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;
    use crate::raster::gpu::shared;

    fn scan_on_device(values: &[u32]) -> Vec<u32> {
        let ctx = shared().expect("a wgpu adapter");
        let scanner = Scanner::new(ctx).unwrap();
        let data = buffers::upload(ctx, "data", values);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        scanner.record(ctx, &mut enc, &data, values.len() as u32);
        ctx.queue.submit([enc.finish()]);
        buffers::read(ctx, &data, values.len()).unwrap()
    }

    #[test]
    fn exclusive_scan_matches_the_host_for_one_two_and_three_levels() {
        let mut rng = Pcg64::seed_from_u64(11);
        // 1 block, a partial second block, and more than 1024 blocks (three levels).
        for n in [0usize, 1, 5, 1024, 1025, 3000, 1024 * 1024 + 77] {
            let values: Vec<u32> = (0..n).map(|_| rng.random_range(0..20)).collect();
            let mut want = Vec::with_capacity(n);
            let mut sum = 0u32;
            for &v in &values {
                want.push(sum);
                sum += v;
            }
            assert_eq!(scan_on_device(&values), want, "n = {n}");
        }
    }

    #[test]
    fn an_overflowing_sum_saturates_instead_of_wrapping() {
        let values = vec![u32::MAX / 2, u32::MAX / 2, 7, 1, 0];
        let out = scan_on_device(&values);
        assert_eq!(out[..3], [0, u32::MAX / 2, u32::MAX - 1]);
        assert_eq!(out[3..], [u32::MAX, u32::MAX], "saturated, not wrapped");
    }
}
