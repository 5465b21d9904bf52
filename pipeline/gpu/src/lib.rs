//! holorig-gpu: the one place that opens the GPU. The wgpu instance, adapter, device and queue
//! that the GPU CGH (holorig-cgh-gpu) and the SLM window (holorig-slm) share, so that a hologram
//! computed on the GPU reaches the window's textures on the same device.
//!
//! Vulkan only (Mesa's lavapipe where there is no GPU). The adapter is chosen by (part of) its
//! name ([`Gpu::open`], or the `HOLORIG_GPU_ADAPTER` variable through [`Gpu::from_env`]),
//! preferring a discrete GPU.

#![warn(missing_docs)]

/// Name of the environment variable that picks an adapter by (part of) its name.
pub const ADAPTER_ENV: &str = "HOLORIG_GPU_ADAPTER";

/// Why no device could be opened.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter (or none whose name contains the filter).
    #[error(
        "no GPU adapter{}; adapters found: [{}] (on Linux, Mesa's lavapipe comes with the packages mesa-vulkan-drivers and libvulkan1)",
        .filter.as_ref().map_or(String::new(), |f| format!(" whose name contains {f:?}")),
        .available.join(", ")
    )]
    NoAdapter {
        /// The name filter asked for, if any.
        filter: Option<String>,
        /// Names of every adapter seen.
        available: Vec<String>,
    },
    /// The adapter refused to open a device.
    #[error("opening a device on {adapter}: {message}")]
    Device {
        /// Adapter name.
        adapter: String,
        /// wgpu's message.
        message: String,
    },
}

/// An opened GPU: the instance (a window's surface must be made by it), the adapter, its device
/// and queue. Cloning shares the same device.
#[derive(Clone)]
pub struct Gpu {
    /// The wgpu instance the adapter came from.
    pub instance: wgpu::Instance,
    /// The adapter the device was made from.
    pub adapter: wgpu::Adapter,
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// The adapter's name as the driver reports it (e.g. "llvmpipe (LLVM 19.1.7, 256 bits)").
    pub adapter_name: String,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu")
            .field("adapter_name", &self.adapter_name)
            .finish_non_exhaustive()
    }
}

/// Order of preference of the device types (lower is better).
fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        _ => 3,
    }
}

impl Gpu {
    /// Opens a device on the first Vulkan adapter whose name contains `filter` (case-insensitive;
    /// `None`: any), preferring a discrete GPU, then an integrated one, then anything else (a CPU
    /// rasteriser such as lavapipe). The device gets the adapter's full limits (large fields need
    /// large storage buffers).
    ///
    /// Errors: [`GpuError::NoAdapter`] (with every adapter's name), [`GpuError::Device`].
    pub fn open(filter: Option<&str>) -> Result<Self, GpuError> {
        // No display handle: wgpu's Vulkan instance still enables the surface extensions, so a
        // window's surface can be made by it later.
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::VULKAN,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::VULKAN));
        let available: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
        let want = filter.map(str::to_lowercase);
        let adapter = adapters
            .into_iter()
            .filter(|a| {
                want.as_ref()
                    .is_none_or(|f| a.get_info().name.to_lowercase().contains(f))
            })
            .min_by_key(|a| rank(a.get_info().device_type))
            .ok_or_else(|| GpuError::NoAdapter {
                filter: filter.map(str::to_string),
                available,
            })?;
        let adapter_name = adapter.get_info().name;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("holorig"),
            required_features: wgpu::Features::empty(),
            required_limits: adapter.limits(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device {
            adapter: adapter_name.clone(),
            message: e.to_string(),
        })?;
        Ok(Self {
            instance,
            adapter,
            device,
            queue,
            adapter_name,
        })
    }

    /// [`Gpu::open`] with the filter taken from `HOLORIG_GPU_ADAPTER` (unset or empty: any
    /// adapter).
    pub fn from_env() -> Result<Self, GpuError> {
        let filter = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
        Self::open(filter.as_deref())
    }
}

/// A display that shows frames copied from textures on its own GPU (an SLM window on the same
/// adapter): whoever computes the frame on the GPU hands the textures over and nothing goes
/// through host memory.
pub trait TextureDisplay {
    /// Why a frame could not be shown.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Show one frame: `planes` are `R8Unorm` textures of the display's size with
    /// `COPY_SRC`, one per wavelength in the display's order, on the display's GPU.
    fn present_textures(&mut self, planes: &[wgpu::Texture]) -> Result<(), Self::Error>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discrete_is_preferred_over_integrated_over_software() {
        let order = [
            wgpu::DeviceType::DiscreteGpu,
            wgpu::DeviceType::IntegratedGpu,
            wgpu::DeviceType::VirtualGpu,
            wgpu::DeviceType::Cpu,
        ];
        for pair in order.windows(2) {
            assert!(rank(pair[0]) < rank(pair[1]), "{pair:?}");
        }
        assert_eq!(rank(wgpu::DeviceType::Other), rank(wgpu::DeviceType::Cpu));
    }

    #[test]
    fn a_filter_that_matches_nothing_lists_the_adapters_and_the_packages() {
        let e = Gpu::open(Some("no-such-adapter-anywhere")).unwrap_err();
        let GpuError::NoAdapter { filter, available } = &e else {
            panic!("{e}");
        };
        assert_eq!(filter.as_deref(), Some("no-such-adapter-anywhere"));
        // Every adapter the instance sees is named (the message says what there is instead).
        let any = Gpu::open(None).expect("the tests need a Vulkan adapter (lavapipe will do)");
        assert!(available.contains(&any.adapter_name), "{e}");
        let text = e.to_string();
        assert!(text.contains("mesa-vulkan-drivers"), "{text}");
        assert!(text.contains(&any.adapter_name), "{text}");
        // The filter is case-insensitive.
        let upper = Gpu::open(Some(&any.adapter_name.to_uppercase())).expect("by name");
        assert_eq!(upper.adapter_name, any.adapter_name);
    }
}
