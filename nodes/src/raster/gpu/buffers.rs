//! Buffer and kernel plumbing every GPU stage shares: uploads, zeroed buffers, readbacks,
//! compute pipelines from WGSL, and 1D dispatch sizes past the 65535-workgroup limit.

use anyhow::{Result, anyhow};
use wgpu::util::DeviceExt;

use super::context::GpuContext;

/// Storage buffers are never empty: a zero-sized binding is invalid, so tiny ones are padded.
const MIN_BYTES: u64 = 16;

pub const STORAGE: wgpu::BufferUsages =
    wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_SRC).union(wgpu::BufferUsages::COPY_DST);

/// A storage buffer holding `data` (padded when shorter than 16 bytes).
pub fn upload<T: bytemuck::Pod>(ctx: &GpuContext, label: &str, data: &[T]) -> wgpu::Buffer {
    let bytes: &[u8] = bytemuck::cast_slice(data);
    if (bytes.len() as u64) < MIN_BYTES {
        let mut padded = bytes.to_vec();
        padded.resize(MIN_BYTES as usize, 0);
        return ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: &padded,
            usage: STORAGE,
        });
    }
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytes,
        usage: STORAGE,
    })
}

/// A uniform buffer holding one plain-old-data struct.
pub fn uniform<T: bytemuck::Pod>(ctx: &GpuContext, label: &str, value: &T) -> wgpu::Buffer {
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some(label),
        contents: bytemuck::bytes_of(value),
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
    })
}

/// A zero-filled storage buffer of `bytes` bytes (at least 16).
pub fn zeros(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    // wgpu zero-initialises new buffers, so no upload is needed.
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(MIN_BYTES).next_multiple_of(4),
        usage: STORAGE,
        mapped_at_creation: false,
    })
}

/// Copies the first `count` elements of `buffer` back to the host (waits for the GPU).
pub fn read<T: bytemuck::Pod>(ctx: &GpuContext, buffer: &wgpu::Buffer, count: usize) -> Result<Vec<T>> {
    let bytes = (count * std::mem::size_of::<T>()) as u64;
    if bytes == 0 {
        return Ok(Vec::new());
    }
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: bytes.next_multiple_of(4),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
    encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, bytes.next_multiple_of(4));
    ctx.queue.submit([encoder.finish()]);
    let slice = staging.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.wait()?;
    rx.recv()
        .map_err(|_| anyhow!("GPU readback was dropped"))?
        .map_err(|e| anyhow!("mapping a GPU buffer for readback: {e}"))?;
    let data = slice.get_mapped_range().map_err(|e| anyhow!("reading a mapped GPU buffer: {e}"))?;
    let out = bytemuck::pod_collect_to_vec::<u8, T>(&data[..bytes as usize]);
    drop(data);
    staging.unmap();
    Ok(out)
}

/// A compute pipeline: one WGSL entry point with the layout WGSL declares.
pub struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub name: &'static str,
}

impl Kernel {
    pub fn new(ctx: &GpuContext, module: &wgpu::ShaderModule, entry: &'static str) -> Kernel {
        let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Kernel { pipeline, name: entry }
    }

    /// Records one dispatch binding `buffers` to group 0 in binding order.
    pub fn dispatch(
        &self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        buffers: &[&wgpu::Buffer],
        groups: [u32; 3],
    ) {
        let layout = self.pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        let group = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.name),
            layout: &layout,
            entries: &entries,
        });
        let mut pass =
            encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(self.name), timestamp_writes: None });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, &group, &[]);
        pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
    }
}

/// Runs `f` with the device's validation and out-of-memory errors captured (wgpu would
/// otherwise panic in its uncaptured-error handler); returns f's result and the first error,
/// out of memory before validation.
pub fn with_device_errors<T>(ctx: &GpuContext, f: impl FnOnce() -> T) -> (T, Option<wgpu::Error>) {
    let validation = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let memory = ctx.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let out = f();
    let oom = pollster::block_on(memory.pop());
    let invalid = pollster::block_on(validation.pop());
    (out, oom.or(invalid))
}

/// A WGSL module, with wgpu's validation errors turned into an error naming the file.
pub fn shader(ctx: &GpuContext, name: &str, source: &str) -> Result<wgpu::ShaderModule> {
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(name),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    if let Some(e) = pollster::block_on(scope.pop()) {
        return Err(anyhow!("shader {name} does not compile on {}: {e}", ctx.info.name));
    }
    Ok(module)
}

/// Workgroups covering `n` invocations of `size` each, spread over x and y so no
/// dimension passes the 65535 limit. Kernels index `gid.x + gid.y * num_workgroups.x * size`.
pub fn groups_1d(n: usize, size: u32) -> [u32; 3] {
    let total = n.div_ceil(size as usize).max(1) as u32;
    if total <= 65535 { [total, 1, 1] } else { [65535, total.div_ceil(65535), 1] }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOUBLE: &str = "
@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> dst: array<f32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if i < arrayLength(&src) { dst[i] = 2.0 * src[i]; }
}";

    #[test]
    fn a_kernel_round_trips_through_the_device() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter (CI installs Mesa's software Vulkan)");
        let data: Vec<f32> = (0..1000).map(|i| i as f32 * 0.5).collect();
        let src = upload(ctx, "src", &data);
        let dst = zeros(ctx, "dst", 4000);
        let kernel = Kernel::new(ctx, &shader(ctx, "double", DOUBLE).unwrap(), "main");
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        kernel.dispatch(ctx, &mut enc, &[&src, &dst], groups_1d(data.len(), 64));
        ctx.queue.submit([enc.finish()]);
        let out: Vec<f32> = read(ctx, &dst, data.len()).unwrap();
        assert!(out.iter().zip(&data).all(|(o, d)| *o == 2.0 * d), "doubled values came back");
    }

    #[test]
    fn a_broken_shader_is_an_error_naming_it() {
        let ctx = crate::raster::gpu::shared().expect("a wgpu adapter");
        let e = shader(ctx, "broken.wgsl", "fn main( {").expect_err("a parse error");
        assert!(format!("{e}").contains("broken.wgsl"), "{e}");
    }

    #[test]
    fn dispatch_sizes_stay_under_the_limit() {
        assert_eq!(groups_1d(0, 64), [1, 1, 1]);
        assert_eq!(groups_1d(64 * 65535, 64), [65535, 1, 1]);
        let g = groups_1d(64 * 65536, 64);
        assert!(g[0] <= 65535 && g[0] as u64 * g[1] as u64 * 64 >= 64 * 65536);
    }
}
