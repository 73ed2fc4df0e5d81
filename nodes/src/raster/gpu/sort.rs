//! A stable LSD radix sort of (u32 key, u32 value) buffers on the device, 8 bits per pass
//! (shaders/radix_sort.wgsl): the depth sort and the tile sort of the forward, and any
//! backward that needs pairs grouped by splat. Integer work only: the same input gives the
//! same output on every run, and equal keys keep their input order.

use anyhow::{Result, bail};

use super::buffers::{self, Kernel};
use super::context::GpuContext;
use super::scan::Scanner;

const SOURCE: &str = include_str!("../../../../shaders/radix_sort.wgsl");
/// Pairs per workgroup (BLOCK in radix_sort.wgsl) and bits per pass.
const BLOCK: u32 = 2048;
const DIGIT_BITS: u32 = 8;
const RADIX: u64 = 1 << DIGIT_BITS;

/// The sort's kernels, compiled once; `record` may be called any number of times.
pub struct RadixSorter {
    histogram: Kernel,
    scatter: Kernel,
    scanner: Scanner,
}

impl RadixSorter {
    pub fn new(ctx: &GpuContext) -> Result<RadixSorter> {
        let module = buffers::shader(ctx, "radix_sort.wgsl", SOURCE)?;
        Ok(RadixSorter {
            histogram: Kernel::new(ctx, &module, "histogram"),
            scatter: Kernel::new(ctx, &module, "scatter"),
            scanner: Scanner::new(ctx)?,
        })
    }

    /// Records, into `encoder`, a stable sort of the first `count` pairs (keys[i], values[i])
    /// by key, in place. Keys must be below 2^key_bits (1..=32): only that many low bits are
    /// sorted on, in ceil(key_bits / 8) passes, so narrow keys (tile ids) cost fewer passes.
    pub fn record(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        keys: &wgpu::Buffer,
        values: &wgpu::Buffer,
        count: u32,
        key_bits: u32,
    ) -> Result<()> {
        if !(1..=32).contains(&key_bits) {
            bail!("radix sort: key_bits must be 1..=32, got {key_bits}");
        }
        let bytes = count as u64 * 4;
        if keys.size() < bytes || values.size() < bytes {
            bail!("radix sort: {count} pairs do not fit buffers of {} and {} bytes", keys.size(), values.size());
        }
        let blocks = count.div_ceil(BLOCK);
        let hist_bytes = RADIX * blocks as u64 * 4;
        let limit = ctx.limits.max_storage_buffer_binding_size;
        if bytes > limit || hist_bytes > limit {
            bail!(
                "radix sort of {count} pairs needs {} byte buffers, over this GPU's storage binding limit of {limit} bytes ({})",
                bytes.max(hist_bytes),
                ctx.info.name
            );
        }
        if count <= 1 {
            return Ok(());
        }
        let spare_keys = buffers::zeros(ctx, "sort spare keys", bytes);
        let spare_values = buffers::zeros(ctx, "sort spare values", bytes);
        let hist = buffers::zeros(ctx, "sort histogram", hist_bytes);
        let groups = buffers::groups_1d(count as usize, BLOCK);
        let passes = key_bits.div_ceil(DIGIT_BITS);
        for pass in 0..passes {
            let params = buffers::uniform(ctx, "sort params", &[count, pass * DIGIT_BITS, blocks, 0]);
            let (src_k, src_v, dst_k, dst_v) = if pass % 2 == 0 {
                (keys, values, &spare_keys, &spare_values)
            } else {
                (&spare_keys, &spare_values, keys, values)
            };
            self.histogram.dispatch(ctx, encoder, &[&params, src_k, &hist], groups);
            self.scanner.record(ctx, encoder, &hist, RADIX as u32 * blocks);
            self.scatter.dispatch(ctx, encoder, &[&params, src_k, &hist, src_v, dst_k, dst_v], groups);
        }
        if passes % 2 == 1 {
            encoder.copy_buffer_to_buffer(&spare_keys, 0, keys, 0, bytes);
            encoder.copy_buffer_to_buffer(&spare_values, 0, values, 0, bytes);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    use super::*;
    use crate::raster::gpu::shared;

    fn sort_on_device(keys: &[u32], values: &[u32], bits: u32) -> (Vec<u32>, Vec<u32>) {
        let ctx = shared().expect("a wgpu adapter");
        let sorter = RadixSorter::new(ctx).unwrap();
        let (k, v) = (buffers::upload(ctx, "keys", keys), buffers::upload(ctx, "values", values));
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        sorter.record(ctx, &mut enc, &k, &v, keys.len() as u32, bits).unwrap();
        ctx.queue.submit([enc.finish()]);
        (buffers::read(ctx, &k, keys.len()).unwrap(), buffers::read(ctx, &v, keys.len()).unwrap())
    }

    /// The host's stable sort by key (values = input positions show stability).
    fn expected(keys: &[u32], values: &[u32]) -> (Vec<u32>, Vec<u32>) {
        let mut pairs: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
        pairs.sort_by_key(|p| p.0);
        pairs.into_iter().unzip()
    }

    #[test]
    fn sorts_stably_like_the_host_for_any_size_and_key_width() {
        let mut rng = Pcg64::seed_from_u64(7);
        // 0 and 1 element, one partial block, several blocks (2048 per workgroup), odd and even passes.
        for (n, bits, distinct) in [
            (0usize, 32u32, 1u64 << 32),
            (1, 32, 1 << 32),
            (200, 8, 5),
            (5000, 12, 4096),
            (20_000, 32, 1 << 32),
            (70_001, 20, 300),
            (70_001, 32, 40),
        ] {
            let keys: Vec<u32> = (0..n).map(|_| rng.random_range(0..distinct.min(1 << bits)) as u32).collect();
            let values: Vec<u32> = (0..n as u32).collect();
            let got = sort_on_device(&keys, &values, bits);
            assert_eq!(got, expected(&keys, &values), "n {n}, {bits} bits, {distinct} distinct keys");
        }
    }

    #[test]
    fn equal_keys_keep_their_order_whatever_the_values() {
        // Values not in ascending order, all keys equal or in two classes: stability alone decides.
        let n = 9000;
        let keys: Vec<u32> = (0..n).map(|i| (i % 3 == 0) as u32 * 0x8000_0000).collect();
        let values: Vec<u32> = (0..n).map(|i| (n - i) * 7).collect();
        assert_eq!(sort_on_device(&keys, &values, 32), expected(&keys, &values));
    }

    #[test]
    fn bad_key_widths_are_errors() {
        let ctx = shared().expect("a wgpu adapter");
        let sorter = RadixSorter::new(ctx).unwrap();
        let b = buffers::zeros(ctx, "b", 64);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        assert!(sorter.record(ctx, &mut enc, &b, &b, 4, 0).is_err());
        assert!(sorter.record(ctx, &mut enc, &b, &b, 4, 33).is_err());
        assert!(sorter.record(ctx, &mut enc, &b, &b, 100, 8).is_err(), "100 pairs do not fit 64 bytes");
    }
}
