//! Loading the SDK, once per process, behind a cheap shared handle.

use std::sync::{Arc, OnceLock};

/// The loaded SDK; clones share one loaded library.
#[derive(Clone, Debug)]
pub struct Sdk(Arc<k4a_sys::Sdk>);

static SDK: OnceLock<Result<Sdk, k4a_sys::LoadError>> = OnceLock::new();

impl Sdk {
    /// The process's SDK, loaded on first use (see `holorig-k4a-sys` for where it is looked
    /// for). A failure is remembered: the environment does not change under a running process.
    pub fn get() -> Result<Self, crate::K4aError> {
        SDK.get_or_init(|| {
            k4a_sys::Sdk::load().map(|s| {
                route_messages(&s);
                Self(Arc::new(s))
            })
        })
        .clone()
        .map_err(crate::K4aError::from)
    }

    /// The raw bindings' handle.
    pub fn raw(&self) -> &k4a_sys::Sdk {
        &self.0
    }

    /// Where libk4a was loaded from.
    pub fn k4a_path(&self) -> &str {
        self.0.k4a_path()
    }

    /// `Ok` when every function in `checks` (name, whether the loaded library has it) is
    /// there; else the first missing one, before any call (the generated table would panic
    /// on calling it).
    #[cfg_attr(k4a_headers_missing, allow(dead_code))]
    pub(crate) fn require(&self, checks: &[(&'static str, bool)]) -> Result<(), crate::K4aError> {
        match checks.iter().find(|(_, ok)| !ok) {
            Some((function, _)) => Err(crate::K4aError::MissingFunction {
                library: self.k4a_path().to_string(),
                function,
            }),
            None => Ok(()),
        }
    }
}

/// Route the SDK's log (errors and worse) to stderr through [`on_message`] instead of its own
/// stdout logger.
#[cfg(not(k4a_headers_missing))]
fn route_messages(sdk: &k4a_sys::Sdk) {
    use k4a_sys::bindings::k4a_log_level_t;
    if let Ok(set) = sdk.api().k4a_set_debug_message_handler {
        // SAFETY: the callback is a plain function that outlives the library; no context.
        let _ = unsafe {
            set(
                Some(on_message),
                std::ptr::null_mut(),
                k4a_log_level_t::K4A_LOG_LEVEL_ERROR,
            )
        };
    }
}

#[cfg(k4a_headers_missing)]
fn route_messages(_: &k4a_sys::Sdk) {}

/// The SDK's log messages, on stderr. The SDK repeats its Rational6KT deprecation notice on
/// every point it converts; it is printed once.
#[cfg(not(k4a_headers_missing))]
unsafe extern "C" fn on_message(
    _context: *mut std::ffi::c_void,
    _level: k4a_sys::bindings::k4a_log_level_t,
    _file: *const std::ffi::c_char,
    _line: std::ffi::c_int,
    message: *const std::ffi::c_char,
) {
    use std::sync::atomic::{AtomicBool, Ordering};
    static DEPRECATION_SHOWN: AtomicBool = AtomicBool::new(false);
    if message.is_null() {
        return;
    }
    // SAFETY: the SDK passes a NUL-terminated message that lives for the call.
    let text = unsafe { std::ffi::CStr::from_ptr(message) }.to_string_lossy();
    if text.contains("Rational 6KT is deprecated")
        && DEPRECATION_SHOWN.swap(true, Ordering::Relaxed)
    {
        return;
    }
    eprintln!("Azure Kinect SDK: {}", text.trim_end());
}
