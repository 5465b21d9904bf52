//! The SLM as a borderless fullscreen window on its monitor, drawn 1:1 with wgpu.
//!
//! An SLM driven over HDMI/DisplayPort is a monitor: the pattern must reach it untouched. So the
//! window is exactly the monitor's size (no scaling; a monitor of another size is refused), the
//! surface format is a non-sRGB 8-bit format (no colour conversion), and the fragment shader fetches
//! each pixel by its integer coordinate (no sampler, no filtering) and looks it up in the
//! wavelength's LUT (8-bit phase level to SLM grey level), writing grey g as (g, g, g).
//!
//! The winit event loop runs on its own thread (one per process, as winit allows one event loop per
//! process; on X11 it may run off the main thread). Drawing happens on the caller's thread in
//! [`SlmOutput::present`]: wgpu's device, queue and surface are thread-safe, so a frame goes from
//! the caller's plane straight to the GPU texture without a hand-over queue or a copy of ours.
//!
//! Colour-sequential mode shows the planes in turn (one sub-frame per wavelength, each through its
//! LUT) and calls a [`LaserSwitch`] with the wavelength index before each sub-frame.
//!
//! The device and queue are exposed ([`WindowOutput::device`], [`WindowOutput::queue`]), and
//! [`WindowOutput::present_textures`] shows planes that are already textures on that device (a CGH
//! computed on the same GPU reaches the window without a round trip through host memory).

use holorig_core::slm::{SlmError, SlmFrame, SlmGeometry, SlmOutput};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use winit::application::ApplicationHandler;
use winit::dpi::{PhysicalPosition, PhysicalSize};
use winit::event::WindowEvent;
use winit::event_loop::{ActiveEventLoop, EventLoop, EventLoopProxy};
use winit::monitor::MonitorHandle;
use winit::platform::x11::EventLoopBuilderExtX11;
use winit::window::{Fullscreen, Window, WindowId};

pub use holorig_core::slm::MonitorSelector;

/// A monitor of the display.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MonitorInfo {
    /// Its name as the display reports it (empty when it reports none).
    pub name: String,
    /// Left edge on the virtual desktop, pixels.
    pub x: i32,
    /// Top edge on the virtual desktop, pixels.
    pub y: i32,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl std::fmt::Display for MonitorInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "'{}' {}x{}+{}+{}",
            self.name, self.width, self.height, self.x, self.y
        )
    }
}

/// Called before each sub-frame of a colour-sequential output, to switch the lasers.
pub trait LaserSwitch: Send {
    /// Light the laser of wavelength `index` (into the geometry's `wavelengths_m`), `wavelength_m`
    /// metres. The sub-frame for it is drawn right after this returns.
    fn select(&mut self, index: usize, wavelength_m: f64) -> Result<(), SlmError>;
}

/// Colour-sequential operation: the planes are shown in turn, one sub-frame each.
pub struct ColourSequential {
    /// Called with the wavelength index before each sub-frame.
    pub laser_switch: Box<dyn LaserSwitch>,
}

/// How to open a [`WindowOutput`].
pub struct WindowConfig {
    /// Name of the output in errors and the window title.
    pub name: String,
    /// The monitor to cover.
    pub monitor: MonitorSelector,
    /// Present on vertical blank (no tearing); off presents immediately.
    pub vsync: bool,
    /// Grey level for each 8-bit phase level, one table per wavelength of the geometry, in its
    /// order; empty means the identity for every wavelength.
    pub luts: Vec<[u8; 256]>,
    /// Show the planes in turn; `None` needs a geometry of exactly one wavelength.
    pub colour_sequential: Option<ColourSequential>,
}

/// Why the window output could not open or show a frame.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    /// The display could not be reached.
    #[error("SLM window: cannot open the display (DISPLAY={display:?}): {message}")]
    Display {
        /// `$DISPLAY` at the time.
        display: Option<String>,
        /// What the windowing system said.
        message: String,
    },
    /// The selected monitor is not there.
    #[error("SLM window: {wanted} not found; the display has {}", list(found))]
    NoMonitor {
        /// What the config asked for.
        wanted: MonitorSelector,
        /// The monitors the display reports.
        found: Vec<MonitorInfo>,
    },
    /// The monitor is not the SLM's size (the pattern is never scaled).
    #[error("SLM window: monitor {monitor} is {}x{} but the SLM is {slm_width}x{slm_height}", monitor.width, monitor.height)]
    Size {
        /// The monitor.
        monitor: MonitorInfo,
        /// SLM width, pixels.
        slm_width: u32,
        /// SLM height, pixels.
        slm_height: u32,
    },
    /// The config does not fit the geometry.
    #[error("SLM window: {0}")]
    Config(String),
    /// wgpu could not give what the window needs.
    #[error("SLM window: GPU: {0}")]
    Gpu(String),
    /// No GPU device could be opened.
    #[error("SLM window: {0}")]
    Open(#[from] holorig_gpu::GpuError),
}

fn list(found: &[MonitorInfo]) -> String {
    if found.is_empty() {
        return "no monitors".into();
    }
    let names: Vec<String> = found.iter().map(|m| m.to_string()).collect();
    names.join(", ")
}

/// What the display thread is asked to do.
enum Request {
    Monitors(SyncSender<Vec<MonitorInfo>>),
    Open {
        selector: MonitorSelector,
        title: String,
        size: (u32, u32),
        reply: SyncSender<Result<(Arc<Window>, MonitorInfo), WindowError>>,
    },
    Exit,
}

/// The process's display thread, started on first use (winit allows one event loop per process).
struct Display {
    proxy: EventLoopProxy<Request>,
    thread: std::thread::JoinHandle<()>,
}

enum DisplayState {
    NotStarted,
    Running(Display),
    ShutDown,
}

static DISPLAY: Mutex<DisplayState> = Mutex::new(DisplayState::NotStarted);

fn display_error(message: String) -> WindowError {
    WindowError::Display {
        display: std::env::var("DISPLAY").ok(),
        message,
    }
}

fn display_proxy() -> Result<EventLoopProxy<Request>, WindowError> {
    let mut state = DISPLAY.lock().unwrap_or_else(|p| p.into_inner());
    match &*state {
        DisplayState::Running(d) => return Ok(d.proxy.clone()),
        DisplayState::ShutDown => {
            return Err(display_error(
                "the display connection was closed by shutdown_display (one per process)".into(),
            ));
        }
        DisplayState::NotStarted => {}
    }
    let (tx, rx) = sync_channel(1);
    let thread = std::thread::Builder::new()
        .name("slm-display".into())
        .spawn(move || {
            let built = EventLoop::<Request>::with_user_event()
                .with_x11()
                .with_any_thread(true)
                .build();
            let event_loop = match built {
                Ok(l) => l,
                Err(e) => {
                    let _ = tx.send(Err(display_error(e.to_string())));
                    return;
                }
            };
            let _ = tx.send(Ok(event_loop.create_proxy()));
            if let Err(e) = event_loop.run_app(&mut DisplayApp) {
                tracing::error!("SLM display thread ended: {e}");
            }
        })
        .map_err(|e| display_error(format!("cannot start the display thread: {e}")))?;
    let proxy = rx
        .recv()
        .map_err(|_| display_error("the display thread ended at start".into()))??;
    *state = DisplayState::Running(Display {
        proxy: proxy.clone(),
        thread,
    });
    Ok(proxy)
}

/// Close the process's display connection: end the event loop thread and wait for it. Call it
/// after dropping every [`WindowOutput`] and before the X server goes away (Xlib ends the process
/// when its server vanishes under an open connection). Final: winit allows one event loop per
/// process, so no window can be opened afterwards.
pub fn shutdown_display() {
    let mut state = DISPLAY.lock().unwrap_or_else(|p| p.into_inner());
    if let DisplayState::Running(d) = std::mem::replace(&mut *state, DisplayState::ShutDown)
        && d.proxy.send_event(Request::Exit).is_ok()
    {
        let _ = d.thread.join();
    }
}

fn ask<T>(make: impl FnOnce(SyncSender<T>) -> Request) -> Result<T, WindowError> {
    let proxy = display_proxy()?;
    let (tx, rx) = sync_channel(1);
    proxy
        .send_event(make(tx))
        .map_err(|_| display_error("the display thread has ended".into()))?;
    rx.recv()
        .map_err(|_| display_error("the display thread has ended".into()))
}

/// The monitors of the display (`$DISPLAY`), in the order [`MonitorSelector::Index`] counts them.
pub fn monitors() -> Result<Vec<MonitorInfo>, WindowError> {
    ask(Request::Monitors)
}

struct DisplayApp;

fn info(m: &MonitorHandle) -> MonitorInfo {
    let p = m.position();
    let s = m.size();
    MonitorInfo {
        name: m.name().unwrap_or_default(),
        x: p.x,
        y: p.y,
        width: s.width,
        height: s.height,
    }
}

impl DisplayApp {
    fn open(
        event_loop: &ActiveEventLoop,
        selector: &MonitorSelector,
        title: String,
        (width, height): (u32, u32),
    ) -> Result<(Arc<Window>, MonitorInfo), WindowError> {
        let all: Vec<MonitorHandle> = event_loop.available_monitors().collect();
        let handle = match selector {
            MonitorSelector::Primary => event_loop
                .primary_monitor()
                .or_else(|| all.first().cloned()),
            MonitorSelector::Name(n) => {
                all.iter().find(|m| m.name().as_deref() == Some(n)).cloned()
            }
            MonitorSelector::Index(i) => all.get(*i).cloned(),
        };
        let Some(handle) = handle else {
            return Err(WindowError::NoMonitor {
                wanted: selector.clone(),
                found: all.iter().map(info).collect(),
            });
        };
        let monitor = info(&handle);
        if (monitor.width, monitor.height) != (width, height) {
            return Err(WindowError::Size {
                monitor,
                slm_width: width,
                slm_height: height,
            });
        }
        // Position and size as well as the fullscreen request: without a window manager the
        // fullscreen hint does nothing, and the window must still cover the monitor exactly.
        let attributes = Window::default_attributes()
            .with_title(title)
            .with_decorations(false)
            .with_resizable(false)
            .with_position(PhysicalPosition::new(monitor.x, monitor.y))
            .with_inner_size(PhysicalSize::new(width, height))
            .with_fullscreen(Some(Fullscreen::Borderless(Some(handle))));
        let window = event_loop
            .create_window(attributes)
            .map_err(|e| display_error(format!("cannot create the window: {e}")))?;
        window.set_cursor_visible(false);
        Ok((Arc::new(window), monitor))
    }
}

impl ApplicationHandler<Request> for DisplayApp {
    fn resumed(&mut self, _event_loop: &ActiveEventLoop) {}

    fn user_event(&mut self, event_loop: &ActiveEventLoop, request: Request) {
        match request {
            Request::Monitors(reply) => {
                let _ = reply.send(event_loop.available_monitors().map(|m| info(&m)).collect());
            }
            Request::Open {
                selector,
                title,
                size,
                reply,
            } => {
                let _ = reply.send(Self::open(event_loop, &selector, title, size));
            }
            Request::Exit => event_loop.exit(),
        }
    }

    fn window_event(&mut self, _: &ActiveEventLoop, _: WindowId, _: WindowEvent) {}
}

/// The GPU a window output draws with (holorig-gpu's): pass one to [`WindowOutput::open_on`] to
/// share it with a GPU CGH (the surface is made by its instance).
pub use holorig_gpu::Gpu;

const SHADER: &str = r"
@group(0) @binding(0) var plane: texture_2d<f32>;
@group(0) @binding(1) var lut: texture_2d<u32>;

@vertex
fn vs(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    // One triangle covering the viewport.
    let p = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    return vec4<f32>(p * 2.0 - 1.0, 0.0, 1.0);
}

@fragment
fn fs(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    // Pixel centres are at .5: floor gives the integer pixel, fetched without filtering.
    let level = u32(round(textureLoad(plane, vec2<i32>(floor(pos.xy)), 0).r * 255.0));
    let grey = f32(textureLoad(lut, vec2<u32>(level, 0u), 0).r) / 255.0;
    return vec4<f32>(grey, grey, grey, 1.0);
}
";

/// An SLM shown as a borderless fullscreen window (see the module docs).
pub struct WindowOutput {
    name: String,
    geometry: SlmGeometry,
    monitor: MonitorInfo,
    gpu: Gpu,
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    pipeline: wgpu::RenderPipeline,
    /// One R8Unorm texture per wavelength, the frame's planes.
    planes: Vec<wgpu::Texture>,
    /// Plane `i` with LUT `i`.
    bind_groups: Vec<wgpu::BindGroup>,
    switch: Option<Box<dyn LaserSwitch>>,
    presented: u64,
}

impl WindowOutput {
    /// Open the window on a GPU of its own ([`Gpu::from_env`]: the adapter named by
    /// `HOLORIG_GPU_ADAPTER`, else the best one).
    pub fn open(config: WindowConfig, geometry: SlmGeometry) -> Result<Self, WindowError> {
        Self::open_on(Gpu::from_env()?, config, geometry)
    }

    /// Open the window drawing with `gpu` (share the device with a GPU CGH).
    pub fn open_on(
        gpu: Gpu,
        config: WindowConfig,
        geometry: SlmGeometry,
    ) -> Result<Self, WindowError> {
        let n = geometry.wavelengths_m.len();
        if n == 0 {
            return Err(WindowError::Config("the geometry has no wavelength".into()));
        }
        if config.colour_sequential.is_none() && n != 1 {
            return Err(WindowError::Config(format!(
                "the geometry has {n} wavelengths; more than one needs colour-sequential mode"
            )));
        }
        if geometry.bit_depth != 8 {
            return Err(WindowError::Config(format!(
                "bit depth {} (the window shows 8-bit planes)",
                geometry.bit_depth
            )));
        }
        let identity: [u8; 256] = std::array::from_fn(|i| i as u8);
        let luts = match config.luts.len() {
            0 => vec![identity; n],
            l if l == n => config.luts.clone(),
            l => {
                return Err(WindowError::Config(format!("{l} LUTs for {n} wavelengths")));
            }
        };
        let (window, monitor) = ask(|reply| Request::Open {
            selector: config.monitor.clone(),
            title: config.name.clone(),
            size: (geometry.width, geometry.height),
            reply,
        })??;
        let surface = gpu
            .instance
            .create_surface(Arc::clone(&window))
            .map_err(|e| WindowError::Gpu(format!("cannot make a surface for the window: {e}")))?;
        let caps = surface.get_capabilities(&gpu.adapter);
        let format = [
            wgpu::TextureFormat::Bgra8Unorm,
            wgpu::TextureFormat::Rgba8Unorm,
        ]
        .into_iter()
        .find(|f| caps.formats.contains(f))
        .ok_or_else(|| {
            WindowError::Gpu(format!(
                "the surface offers no non-sRGB 8-bit format (it offers {:?})",
                caps.formats
            ))
        })?;
        let present_mode = if config.vsync {
            wgpu::PresentMode::Fifo
        } else if caps.present_modes.contains(&wgpu::PresentMode::Immediate) {
            wgpu::PresentMode::Immediate
        } else {
            wgpu::PresentMode::AutoNoVsync
        };
        surface.configure(
            &gpu.device,
            &wgpu::SurfaceConfiguration {
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                format,
                // sRGB-nonlinear tagging on a Unorm format: the bytes reach the display as written.
                color_space: wgpu::SurfaceColorSpace::Auto,
                width: geometry.width,
                height: geometry.height,
                present_mode,
                desired_maximum_frame_latency: 1,
                alpha_mode: wgpu::CompositeAlphaMode::Opaque,
                view_formats: vec![],
            },
        );
        let device = &gpu.device;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("slm-window"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("slm-window"),
            entries: &[
                texture_entry(0, wgpu::TextureSampleType::Float { filterable: false }),
                texture_entry(1, wgpu::TextureSampleType::Uint),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("slm-window"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("slm-window"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let size = wgpu::Extent3d {
            width: geometry.width,
            height: geometry.height,
            depth_or_array_layers: 1,
        };
        let mut planes = Vec::with_capacity(n);
        let mut bind_groups = Vec::with_capacity(n);
        for lut in &luts {
            let plane = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("slm-plane"),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::R8Unorm,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            let lut_texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("slm-lut"),
                size: wgpu::Extent3d {
                    width: 256,
                    height: 1,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::R8Uint,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            gpu.queue.write_texture(
                lut_texture.as_image_copy(),
                lut,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(256),
                    rows_per_image: Some(1),
                },
                lut_texture.size(),
            );
            let plane_view = plane.create_view(&Default::default());
            let lut_view = lut_texture.create_view(&Default::default());
            bind_groups.push(device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("slm-window"),
                layout: &layout,
                entries: &[
                    wgpu::BindGroupEntry {
                        binding: 0,
                        resource: wgpu::BindingResource::TextureView(&plane_view),
                    },
                    wgpu::BindGroupEntry {
                        binding: 1,
                        resource: wgpu::BindingResource::TextureView(&lut_view),
                    },
                ],
            }));
            planes.push(plane);
        }
        Ok(Self {
            name: config.name,
            geometry,
            monitor,
            gpu,
            window,
            surface,
            pipeline,
            planes,
            bind_groups,
            switch: config.colour_sequential.map(|c| c.laser_switch),
            presented: 0,
        })
    }

    /// The monitor the window covers.
    pub fn monitor(&self) -> &MonitorInfo {
        &self.monitor
    }

    /// The GPU the window draws with (its device and queue: compute and make textures for
    /// [`Self::present_textures`] on them).
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// The GPU device the window draws with (make textures for [`Self::present_textures`] on it).
    pub fn device(&self) -> &wgpu::Device {
        &self.gpu.device
    }

    /// The device's queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.gpu.queue
    }

    /// Frames presented so far.
    pub fn presented(&self) -> u64 {
        self.presented
    }

    /// The X11 window id (for capture), when the window is an X11 one.
    pub fn x11_window(&self) -> Option<u32> {
        use winit::raw_window_handle::{HasWindowHandle, RawWindowHandle};
        match self.window.window_handle().ok()?.as_raw() {
            RawWindowHandle::Xlib(h) => u32::try_from(h.window).ok(),
            RawWindowHandle::Xcb(h) => Some(h.window.get()),
            _ => None,
        }
    }

    /// Show planes that are already on this output's device: one `R8Unorm` texture per
    /// wavelength, the SLM's size, with `COPY_SRC` usage. They are copied GPU-side into the
    /// window's planes; nothing goes through host memory.
    pub fn present_textures<T: std::borrow::Borrow<wgpu::Texture>>(
        &mut self,
        planes: &[T],
    ) -> Result<(), SlmError> {
        let g = &self.geometry;
        if planes.len() != self.planes.len() {
            return Err(self.geometry_error(format!("{} textures", planes.len())));
        }
        for (i, t) in planes.iter().enumerate() {
            let t: &wgpu::Texture = t.borrow();
            if t.format() != wgpu::TextureFormat::R8Unorm
                || (t.width(), t.height()) != (g.width, g.height)
                || !t.usage().contains(wgpu::TextureUsages::COPY_SRC)
            {
                return Err(self.geometry_error(format!(
                    "texture {i}: {}x{} {:?} with usage {:?}",
                    t.width(),
                    t.height(),
                    t.format(),
                    t.usage()
                )));
            }
        }
        // A texture of another device fails validation: caught here as an error, not wgpu's panic.
        let scope = self
            .gpu
            .device
            .push_error_scope(wgpu::ErrorFilter::Validation);
        let mut encoder = self
            .gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("slm-copy"),
            });
        for (src, dst) in planes.iter().zip(&self.planes) {
            let src: &wgpu::Texture = src.borrow();
            encoder.copy_texture_to_texture(src.as_image_copy(), dst.as_image_copy(), dst.size());
        }
        self.gpu.queue.submit([encoder.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(SlmError::Io {
                output: self.name.clone(),
                message: format!("copying the textures: {e}"),
            });
        }
        self.show()
    }

    fn geometry_error(&self, got: String) -> SlmError {
        let g = &self.geometry;
        SlmError::Geometry {
            output: self.name.clone(),
            got,
            expected: format!(
                "{} R8Unorm {}x{} textures with COPY_SRC",
                g.wavelengths_m.len(),
                g.width,
                g.height
            ),
        }
    }

    /// Draw the planes now in the textures: each in turn, after its laser switch.
    fn show(&mut self) -> Result<(), SlmError> {
        for (i, bind_group) in self.bind_groups.iter().enumerate() {
            if let Some(switch) = self.switch.as_mut() {
                switch.select(i, self.geometry.wavelengths_m[i])?;
            }
            let frame = match self.surface.get_current_texture() {
                wgpu::CurrentSurfaceTexture::Success(t)
                | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
                other => {
                    return Err(SlmError::Io {
                        output: self.name.clone(),
                        message: format!("the window's surface gave no image: {other:?}"),
                    });
                }
            };
            let view = frame.texture.create_view(&Default::default());
            let mut encoder =
                self.gpu
                    .device
                    .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some("slm-draw"),
                    });
            {
                let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("slm-draw"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: None,
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, bind_group, &[]);
                pass.draw(0..3, 0..1);
            }
            self.gpu.queue.submit([encoder.finish()]);
            self.window.pre_present_notify();
            self.gpu.queue.present(frame);
        }
        self.presented += 1;
        Ok(())
    }
}

fn texture_entry(binding: u32, sample_type: wgpu::TextureSampleType) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type,
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

impl SlmOutput for WindowOutput {
    fn geometry(&self) -> &SlmGeometry {
        &self.geometry
    }

    /// Upload the planes and show them (in turn, when colour-sequential). Blocks on vertical
    /// blank when vsync is on.
    fn present(&mut self, frame: &SlmFrame) -> Result<(), SlmError> {
        self.check_frame(&self.name, frame)?;
        for (plane, texture) in frame.planes.iter().zip(&self.planes) {
            self.gpu.queue.write_texture(
                texture.as_image_copy(),
                plane,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(frame.width),
                    rows_per_image: Some(frame.height),
                },
                texture.size(),
            );
        }
        self.show()
    }
}

impl holorig_gpu::TextureDisplay for WindowOutput {
    type Error = SlmError;

    fn present_textures(&mut self, planes: &[wgpu::Texture]) -> Result<(), SlmError> {
        WindowOutput::present_textures(self, planes)
    }
}
