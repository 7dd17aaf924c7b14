//! The wgpu device and the linear layer's compute pipeline.

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use crate::Error;

/// Rows and columns of one workgroup's block of outputs (the shader's `TILE`).
const TILE: usize = 16;

/// A GPU device with the encoder's compute pipelines.
pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    linear: wgpu::ComputePipeline,
}

impl Gpu {
    /// The first adapter wgpu offers (a high-performance one first; a software one such as
    /// lavapipe where there is no other), with the pipelines built.
    pub fn new() -> Result<Gpu, Error> {
        pollster::block_on(Self::open())
    }

    async fn open() -> Result<Gpu, Error> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                ..Default::default()
            })
            .await
            .map_err(|e| Error::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("inbetween encoder"),
                required_limits: adapter.limits(),
                ..Default::default()
            })
            .await
            .map_err(|e| Error::Device(format!("{} would not open: {e}", info.name)))?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("linear.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("linear.wgsl").into()),
        });
        let linear = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("linear"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        if let Some(e) = scope.pop().await {
            return Err(Error::Device(format!("building the linear shader: {e}")));
        }
        Ok(Gpu {
            device,
            queue,
            info,
            linear,
        })
    }

    /// The adapter's name and backend (for example `llvmpipe (LLVM 15.0.6, 256 bits), Vulkan`).
    pub fn adapter(&self) -> String {
        format!("{}, {:?}", self.info.name, self.info.backend)
    }

    /// `y = x · wᵀ + b`: `x` is `[m, k]`, `w` is `[n, k]` (one row per output, candle's
    /// `Linear`), `b` is `[n]`; `y` is `[m, n]`, row-major, accumulated in f32.
    pub fn linear(
        &self,
        x: &[f32],
        m: usize,
        k: usize,
        w: &[f32],
        n: usize,
        b: Option<&[f32]>,
    ) -> Result<Vec<f32>, Error> {
        check_shapes(x, m, k, w, n, b)?;
        if m == 0 || n == 0 {
            return Ok(Vec::new());
        }
        if k == 0 {
            let row = b.map_or_else(|| vec![0.0; n], <[f32]>::to_vec);
            return Ok(row.repeat(m));
        }
        let limits = self.device.limits();
        let largest = (m * k).max(n * k).max(m * n) * 4;
        if largest as u64 > limits.max_storage_buffer_binding_size {
            return Err(Error::Shape(format!(
                "a {m} x {k} by {k} x {n} product needs a {largest}-byte buffer; {} binds at most {} bytes",
                self.info.name, limits.max_storage_buffer_binding_size
            )));
        }
        let groups_x = n.div_ceil(TILE);
        let groups_y = m.div_ceil(TILE);
        let most = limits.max_compute_workgroups_per_dimension as usize;
        if groups_x > most || groups_y > most {
            return Err(Error::Shape(format!(
                "a {m} x {n} output needs {groups_y} x {groups_x} workgroups; {} allows {most} a dimension",
                self.info.name
            )));
        }
        let operands = Operands { x, m, k, w, n, b };
        pollster::block_on(self.run_linear(&operands, [groups_x as u32, groups_y as u32]))
    }

    async fn run_linear(&self, o: &Operands<'_>, groups: [u32; 2]) -> Result<Vec<f32>, Error> {
        let Operands { x, m, k, w, n, b } = *o;
        let device = &self.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let storage = |label: &str, data: &[f32]| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(data),
                usage: wgpu::BufferUsages::STORAGE,
            })
        };
        let x_buf = storage("x", x);
        let w_buf = storage("w", w);
        // A binding cannot be empty: without a bias the shader reads none of this one.
        let b_buf = storage("b", b.unwrap_or(&[0.0]));
        let dims = [m as u32, k as u32, n as u32, u32::from(b.is_some())];
        let dims_buf = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dims"),
            contents: bytemuck::cast_slice(&dims),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bytes = (m * n * 4) as wgpu::BufferAddress;
        let y_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("y"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let read_buf = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("y read back"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("linear"),
            layout: &self.linear.get_bind_group_layout(0),
            entries: &[
                entry(0, &x_buf),
                entry(1, &w_buf),
                entry(2, &b_buf),
                entry(3, &y_buf),
                entry(4, &dims_buf),
            ],
        });
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("linear"),
        });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("linear"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.linear);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], 1);
        }
        encoder.copy_buffer_to_buffer(&y_buf, 0, &read_buf, 0, bytes);
        self.queue.submit([encoder.finish()]);
        if let Some(e) = scope.pop().await {
            return Err(Error::Device(format!("the linear product: {e}")));
        }
        let (sender, receiver) = mpsc::channel();
        read_buf.map_async(wgpu::MapMode::Read, .., move |mapped| {
            // The receiver waits below; it cannot be gone.
            let _ = sender.send(mapped);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Device(format!("waiting for the linear product: {e}")))?;
        receiver
            .recv()
            .map_err(|e| Error::Device(format!("reading the product back: {e}")))?
            .map_err(|e| Error::Device(format!("reading the product back: {e}")))?;
        let view = read_buf
            .get_mapped_range(..)
            .map_err(|e| Error::Device(format!("reading the product back: {e}")))?;
        let y: Vec<f32> = bytemuck::cast_slice(&view).to_vec();
        drop(view);
        read_buf.unmap();
        Ok(y)
    }
}

/// A product's operands, checked by [`check_shapes`].
#[derive(Clone, Copy)]
struct Operands<'a> {
    x: &'a [f32],
    m: usize,
    k: usize,
    w: &'a [f32],
    n: usize,
    b: Option<&'a [f32]>,
}

fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

/// The operands fit a `[m, k] · [n, k]ᵀ + [n]` product, with sizes the shader's 32-bit indices
/// reach.
fn check_shapes(
    x: &[f32],
    m: usize,
    k: usize,
    w: &[f32],
    n: usize,
    b: Option<&[f32]>,
) -> Result<(), Error> {
    let size = |a: usize, c: usize, what: &str| {
        a.checked_mul(c)
            .filter(|&s| s <= u32::MAX as usize)
            .ok_or_else(|| Error::Shape(format!("{what} of {a} x {c} values is too large")))
    };
    let xs = size(m, k, "x")?;
    let ws = size(n, k, "w")?;
    size(m, n, "the output")?;
    if x.len() != xs {
        return Err(Error::Shape(format!(
            "x holds {} values, not the {m} x {k} = {xs} asked for",
            x.len()
        )));
    }
    if w.len() != ws {
        return Err(Error::Shape(format!(
            "w holds {} values, not the {n} x {k} = {ws} asked for",
            w.len()
        )));
    }
    if let Some(b) = b {
        if b.len() != n {
            return Err(Error::Shape(format!(
                "the bias holds {} values, not one per output ({n})",
                b.len()
            )));
        }
    }
    Ok(())
}
