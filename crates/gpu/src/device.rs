//! The wgpu device and the encoder layer's compute pipelines.
//!
//! Every shader binds its inputs as read-only storage buffers `0..n`, its output as binding
//! `n` and a uniform block of parameters as binding `n + 1` ([`Gpu::dispatch`]).

use std::sync::mpsc;

use wgpu::util::DeviceExt;

use crate::Error;

/// Rows and columns of one workgroup's block of outputs (`linear.wgsl`'s `TILE`).
const TILE: usize = 16;

/// The linear shader's flags (`linear.wgsl`'s `Dims.flags`).
const HAS_BIAS: u32 = 1;
const RELU: u32 = 2;

/// A GPU device with the encoder's compute pipelines.
pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    linear: wgpu::ComputePipeline,
    add_layer_norm: wgpu::ComputePipeline,
    attention: wgpu::ComputePipeline,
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
        let pipeline = |label: &str, source: &str| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let linear = pipeline("linear.wgsl", include_str!("linear.wgsl"));
        let add_layer_norm = pipeline("add_layer_norm.wgsl", include_str!("add_layer_norm.wgsl"));
        let attention = pipeline("attention.wgsl", include_str!("attention.wgsl"));
        if let Some(e) = scope.pop().await {
            return Err(Error::Device(format!("building the shaders: {e}")));
        }
        Ok(Gpu {
            device,
            queue,
            info,
            linear,
            add_layer_norm,
            attention,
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
        self.product(Operands { x, m, k, w, n, b }, false)
    }

    /// [`Gpu::linear`] with the ReLU applied to every output (the feed-forward's first layer).
    pub fn linear_relu(
        &self,
        x: &[f32],
        m: usize,
        k: usize,
        w: &[f32],
        n: usize,
        b: Option<&[f32]>,
    ) -> Result<Vec<f32>, Error> {
        self.product(Operands { x, m, k, w, n, b }, true)
    }

    fn product(&self, o: Operands<'_>, relu: bool) -> Result<Vec<f32>, Error> {
        let Operands { x, m, k, w, n, b } = o;
        check_shapes(&o)?;
        if m == 0 || n == 0 {
            return Ok(Vec::new());
        }
        if k == 0 {
            let row: Vec<f32> = b
                .map_or_else(|| vec![0.0; n], <[f32]>::to_vec)
                .into_iter()
                .map(|v| if relu { v.max(0.0) } else { v })
                .collect();
            return Ok(row.repeat(m));
        }
        let groups = [n.div_ceil(TILE), m.div_ceil(TILE), 1];
        let flags = if b.is_some() { HAS_BIAS } else { 0 } | if relu { RELU } else { 0 };
        let params = words(&[m as u32, k as u32, n as u32, flags]);
        // A binding cannot be empty: without a bias the shader reads none of this one.
        let inputs = [x, w, b.unwrap_or(&[0.0])];
        pollster::block_on(self.dispatch(&self.linear, "linear", &inputs, &params, m * n, groups))
    }

    /// `y = layer_norm(x + r) · γ + β` per row of `d` values (`x` and `r` are `[rows, d]`, `γ`
    /// and `β` are `[d]`): the mean and the biased variance of each row, as candle's and
    /// PyTorch's layer norm, with `eps` under the square root. The encoder's post-norm residual.
    pub fn add_layer_norm(
        &self,
        x: &[f32],
        r: &[f32],
        rows: usize,
        d: usize,
        (gamma, beta): (&[f32], &[f32]),
        eps: f32,
    ) -> Result<Vec<f32>, Error> {
        let values = rows
            .checked_mul(d)
            .filter(|&s| s <= u32::MAX as usize)
            .ok_or_else(|| Error::Shape(format!("{rows} rows of {d} values are too many")))?;
        for (name, len, want) in [
            ("x", x.len(), values),
            ("the residual", r.len(), values),
            ("the scale", gamma.len(), d),
            ("the shift", beta.len(), d),
        ] {
            if len != want {
                return Err(Error::Shape(format!(
                    "{name} holds {len} values, not the {want} that {rows} rows of {d} need"
                )));
            }
        }
        if !(eps.is_finite() && eps > 0.0) {
            return Err(Error::Shape(format!(
                "the layer norm's eps must be above 0 (got {eps})"
            )));
        }
        if values == 0 {
            return Ok(Vec::new());
        }
        let mut params = words(&[rows as u32, d as u32]);
        params.extend(eps.to_ne_bytes());
        params.extend([0u8; 4]);
        pollster::block_on(self.dispatch(
            &self.add_layer_norm,
            "add_layer_norm",
            &[x, r, gamma, beta],
            &params,
            values,
            [rows, 1, 1],
        ))
    }

    /// Multi-head self-attention of `[batch * tokens, 3 * d]` packed queries, keys and values
    /// (per token: all query heads, then the key heads, then the value heads, as the CPU
    /// kernel's `attention` takes them) into the `[batch * tokens, d]` context:
    /// `softmax(q · kᵀ / √dh) · v` per sequence and head, `dh = d / heads` at most 128.
    pub fn attention(
        &self,
        qkv: &[f32],
        (batch, tokens): (usize, usize),
        heads: usize,
        d: usize,
    ) -> Result<Vec<f32>, Error> {
        if heads == 0 || !d.is_multiple_of(heads) || d / heads > 128 {
            return Err(Error::Shape(format!(
                "{heads} heads over a width of {d}: the width must be a multiple of the heads, \
                 at most 128 a head"
            )));
        }
        let rows = batch
            .checked_mul(tokens)
            .filter(|&r| r.checked_mul(3 * d).is_some_and(|v| v <= u32::MAX as usize))
            .ok_or_else(|| Error::Shape(format!("{batch} x {tokens} tokens are too many")))?;
        if qkv.len() != rows * 3 * d {
            return Err(Error::Shape(format!(
                "the packed queries, keys and values hold {} values, not the {rows} x {} that \
                 {batch} sequences of {tokens} tokens need",
                qkv.len(),
                3 * d
            )));
        }
        if rows == 0 {
            return Ok(Vec::new());
        }
        let params = words(&[batch as u32, tokens as u32, heads as u32, d as u32]);
        let groups = [(rows * heads).div_ceil(64), 1, 1];
        pollster::block_on(self.dispatch(
            &self.attention,
            "attention",
            &[qkv],
            &params,
            rows * d,
            groups,
        ))
    }

    /// Runs `pipeline` once over `groups` workgroups with `inputs` bound as read-only storage
    /// (bindings `0..n`), an output of `out_len` values (binding `n`) and `params` as a uniform
    /// block (binding `n + 1`), in an error scope; the output read back.
    async fn dispatch(
        &self,
        pipeline: &wgpu::ComputePipeline,
        label: &str,
        inputs: &[&[f32]],
        params: &[u8],
        out_len: usize,
        groups: [usize; 3],
    ) -> Result<Vec<f32>, Error> {
        let device = &self.device;
        let limits = device.limits();
        let largest = inputs
            .iter()
            .map(|i| i.len())
            .max()
            .unwrap_or(0)
            .max(out_len)
            * 4;
        if largest as u64 > limits.max_storage_buffer_binding_size {
            return Err(Error::Shape(format!(
                "{label} needs a {largest}-byte buffer; {} binds at most {} bytes",
                self.info.name, limits.max_storage_buffer_binding_size
            )));
        }
        let most = limits.max_compute_workgroups_per_dimension as usize;
        if groups.iter().any(|&g| g > most) {
            return Err(Error::Shape(format!(
                "{label} needs {groups:?} workgroups; {} allows {most} a dimension",
                self.info.name
            )));
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut buffers: Vec<wgpu::Buffer> = inputs
            .iter()
            .map(|data| {
                device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                    label: Some(label),
                    contents: bytemuck::cast_slice(data),
                    usage: wgpu::BufferUsages::STORAGE,
                })
            })
            .collect();
        let bytes = (out_len * 4) as wgpu::BufferAddress;
        let out = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let read = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        buffers.push(out);
        buffers.push(
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: params,
                usage: wgpu::BufferUsages::UNIFORM,
            }),
        );
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(binding, buffer)| wgpu::BindGroupEntry {
                binding: binding as u32,
                resource: buffer.as_entire_binding(),
            })
            .collect();
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut encoder =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(label) });
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(label),
                timestamp_writes: None,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0] as u32, groups[1] as u32, groups[2] as u32);
        }
        let out = &buffers[inputs.len()];
        encoder.copy_buffer_to_buffer(out, 0, &read, 0, bytes);
        self.queue.submit([encoder.finish()]);
        if let Some(e) = scope.pop().await {
            return Err(Error::Device(format!("{label}: {e}")));
        }
        let (sender, receiver) = mpsc::channel();
        read.map_async(wgpu::MapMode::Read, .., move |mapped| {
            // The receiver waits below; it cannot be gone.
            let _ = sender.send(mapped);
        });
        let failed = |e: &dyn std::fmt::Display| Error::Device(format!("{label}, read back: {e}"));
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| failed(&e))?;
        receiver
            .recv()
            .map_err(|e| failed(&e))?
            .map_err(|e| failed(&e))?;
        let view = read.get_mapped_range(..).map_err(|e| failed(&e))?;
        let values: Vec<f32> = bytemuck::cast_slice(&view).to_vec();
        drop(view);
        read.unmap();
        Ok(values)
    }
}

/// `u32` words as the uniform block's bytes.
fn words(values: &[u32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_ne_bytes()).collect()
}

/// The operands fit a `[m, k] · [n, k]ᵀ + [n]` product, with sizes the shader's 32-bit indices
/// reach.
fn check_shapes(o: &Operands<'_>) -> Result<(), Error> {
    let Operands { x, m, k, w, n, b } = *o;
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
