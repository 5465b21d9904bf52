//! The SDK's calibration: `k4a_calibration_get_from_raw` on a device's raw blob, its
//! mode-specific intrinsics and extrinsics in holorig's types, and its point conversions.
//!
//! `k4a_calibration_t` is a plain value (nothing to free). The SDK computes in `f32`
//! millimetres; these functions take and return `f64` metres, except for depths, which stay in
//! the depth image's millimetres.

use crate::{K4aError, Sdk};
#[cfg(not(k4a_headers_missing))]
use holorig_core::camera::{CameraCalibration, DistortionModel};
use holorig_core::camera::{DeviceCalibration, Intrinsics};
use holorig_core::transform::RigidTransform;
use holorig_k4a_calibration::{ColorResolution, DepthMode};

#[cfg(not(k4a_headers_missing))]
use k4a_sys::bindings as ffi;

#[cfg(not(k4a_headers_missing))]
pub(crate) use imp::{color_resolution as sdk_color_resolution, depth_mode as sdk_depth_mode};

/// A camera of the device, as the SDK's conversions name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Camera {
    /// The depth (and IR) camera: the device frame.
    Depth,
    /// The colour camera.
    Color,
}

/// The SDK's calibration of one device in one depth mode and colour resolution.
#[derive(Clone)]
pub struct SdkCalibration {
    #[cfg(not(k4a_headers_missing))]
    sdk: Sdk,
    #[cfg(not(k4a_headers_missing))]
    raw: ffi::k4a_calibration_t,
    #[cfg(k4a_headers_missing)]
    never: std::convert::Infallible,
}

impl std::fmt::Debug for SdkCalibration {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SdkCalibration").finish_non_exhaustive()
    }
}

#[cfg(not(k4a_headers_missing))]
mod imp {
    use super::*;

    pub(super) fn camera_type(c: Camera) -> ffi::k4a_calibration_type_t {
        match c {
            Camera::Depth => ffi::k4a_calibration_type_t::K4A_CALIBRATION_TYPE_DEPTH,
            Camera::Color => ffi::k4a_calibration_type_t::K4A_CALIBRATION_TYPE_COLOR,
        }
    }

    pub(crate) fn depth_mode(m: DepthMode) -> ffi::k4a_depth_mode_t {
        use ffi::k4a_depth_mode_t as D;
        match m {
            DepthMode::NfovBinned => D::K4A_DEPTH_MODE_NFOV_2X2BINNED,
            DepthMode::NfovUnbinned => D::K4A_DEPTH_MODE_NFOV_UNBINNED,
            DepthMode::WfovBinned => D::K4A_DEPTH_MODE_WFOV_2X2BINNED,
            DepthMode::WfovUnbinned => D::K4A_DEPTH_MODE_WFOV_UNBINNED,
        }
    }

    pub(crate) fn color_resolution(r: ColorResolution) -> ffi::k4a_color_resolution_t {
        use ffi::k4a_color_resolution_t as C;
        match r {
            ColorResolution::R720p => C::K4A_COLOR_RESOLUTION_720P,
            ColorResolution::R1080p => C::K4A_COLOR_RESOLUTION_1080P,
            ColorResolution::R1440p => C::K4A_COLOR_RESOLUTION_1440P,
            ColorResolution::R1536p => C::K4A_COLOR_RESOLUTION_1536P,
            ColorResolution::R2160p => C::K4A_COLOR_RESOLUTION_2160P,
            ColorResolution::R3072p => C::K4A_COLOR_RESOLUTION_3072P,
        }
    }

    /// Fail cleanly, before any call, when the loaded SDK lacks one of the functions used here
    /// (the generated table would panic on the call).
    pub(super) fn require(sdk: &Sdk) -> Result<(), K4aError> {
        let api = sdk.raw().api();
        let checks: [(&'static str, bool); 4] = [
            (
                "k4a_calibration_get_from_raw",
                api.k4a_calibration_get_from_raw.is_ok(),
            ),
            (
                "k4a_calibration_2d_to_3d",
                api.k4a_calibration_2d_to_3d.is_ok(),
            ),
            (
                "k4a_calibration_3d_to_2d",
                api.k4a_calibration_3d_to_2d.is_ok(),
            ),
            (
                "k4a_calibration_2d_to_2d",
                api.k4a_calibration_2d_to_2d.is_ok(),
            ),
        ];
        sdk.require(&checks)
    }

    pub(super) fn intrinsics(c: &ffi::k4a_calibration_camera_t) -> Result<Intrinsics, K4aError> {
        use ffi::k4a_calibration_model_type_t as M;
        let model = match c.intrinsics.type_ {
            M::K4A_CALIBRATION_LENS_DISTORTION_MODEL_BROWN_CONRADY => DistortionModel::BrownConrady,
            M::K4A_CALIBRATION_LENS_DISTORTION_MODEL_RATIONAL_6KT => DistortionModel::Rational6Kt,
            other => return Err(K4aError::UnsupportedModel(other.0 as i32)),
        };
        // SAFETY: both members of the union are 15 floats; `param` is the named view.
        let p = unsafe { c.intrinsics.parameters.param };
        let f = |x: f32| x as f64;
        Ok(Intrinsics {
            width: c.resolution_width.max(0) as u32,
            height: c.resolution_height.max(0) as u32,
            cx: f(p.cx),
            cy: f(p.cy),
            fx: f(p.fx),
            fy: f(p.fy),
            k: [f(p.k1), f(p.k2), f(p.k3), f(p.k4), f(p.k5), f(p.k6)],
            codx: f(p.codx),
            cody: f(p.cody),
            p1: f(p.p1),
            p2: f(p.p2),
            // The SDK keeps the radius both in the parameters and beside them; the projection
            // uses the one beside.
            metric_radius: f(c.metric_radius),
            model,
        })
    }

    pub(super) fn transform(e: &ffi::k4a_calibration_extrinsics_t) -> RigidTransform {
        let r = e.rotation.map(|x| x as f64);
        let t = e.translation.map(|x| x as f64 * 1e-3);
        RigidTransform::from_row_major(r, t)
    }

    pub(super) fn float3_m(p: [f64; 3]) -> ffi::k4a_float3_t {
        ffi::k4a_float3_t {
            v: p.map(|x| (x * 1e3) as f32),
        }
    }

    pub(super) fn float2(p: [f64; 2]) -> ffi::k4a_float2_t {
        ffi::k4a_float2_t {
            v: p.map(|x| x as f32),
        }
    }

    pub(super) fn check(
        r: ffi::k4a_result_t,
        function: &'static str,
        context: impl FnOnce() -> String,
    ) -> Result<(), K4aError> {
        if r == ffi::k4a_result_t::K4A_RESULT_SUCCEEDED {
            Ok(())
        } else {
            Err(K4aError::Failed {
                function,
                context: context(),
            })
        }
    }
}

#[cfg(not(k4a_headers_missing))]
impl SdkCalibration {
    /// `k4a_calibration_get_from_raw` on a raw calibration blob (the JSON text of
    /// `calibration.json`, as a device or a recording holds it), in one depth mode and colour
    /// resolution.
    pub fn from_raw(
        sdk: &Sdk,
        raw_json: &[u8],
        depth: DepthMode,
        color: ColorResolution,
    ) -> Result<Self, K4aError> {
        imp::require(sdk)?;
        // The SDK reads the buffer as a C string: it must end in NUL.
        let mut buf = raw_json.to_vec();
        if buf.last() != Some(&0) {
            buf.push(0);
        }
        let mut raw = ffi::k4a_calibration_t::default();
        // SAFETY: `buf` is a NUL-terminated buffer of the given size that the SDK only reads
        // (the header's `char *` is not written through); `raw` is a valid out parameter.
        let r = unsafe {
            sdk.raw().api().k4a_calibration_get_from_raw(
                buf.as_mut_ptr().cast(),
                buf.len(),
                imp::depth_mode(depth),
                imp::color_resolution(color),
                &mut raw,
            )
        };
        imp::check(r, "k4a_calibration_get_from_raw", || {
            format!("{} bytes, {depth:?}, {color:?}", raw_json.len())
        })?;
        Ok(Self {
            sdk: sdk.clone(),
            raw,
        })
    }

    fn camera(&self, c: Camera) -> &ffi::k4a_calibration_camera_t {
        match c {
            Camera::Depth => &self.raw.depth_camera_calibration,
            Camera::Color => &self.raw.color_camera_calibration,
        }
    }

    /// The SDK's mode-specific intrinsics of a camera (its `f32` values widened to `f64`).
    pub fn intrinsics(&self, camera: Camera) -> Result<Intrinsics, K4aError> {
        imp::intrinsics(self.camera(camera))
    }

    /// The SDK's transform from camera `from`'s frame to camera `to`'s, metres.
    pub fn extrinsics(&self, from: Camera, to: Camera) -> RigidTransform {
        let (s, t) = (imp::camera_type(from).0, imp::camera_type(to).0);
        imp::transform(&self.raw.extrinsics[s as usize][t as usize])
    }

    /// The SDK's calibration as holorig's model (intrinsics of both cameras, depth to colour).
    pub fn device_calibration(&self) -> Result<DeviceCalibration, K4aError> {
        Ok(DeviceCalibration {
            depth: CameraCalibration {
                intrinsics: self.intrinsics(Camera::Depth)?,
            },
            color: CameraCalibration {
                intrinsics: self.intrinsics(Camera::Color)?,
            },
            depth_to_color: self.extrinsics(Camera::Depth, Camera::Color),
        })
    }

    /// One SDK conversion: `call` runs it and returns its result and output; the output is
    /// scaled to holorig's units and the valid flag mapped to `Option`.
    fn convert<const N: usize>(
        &self,
        function: &'static str,
        context: impl FnOnce() -> String,
        scale: f64,
        call: impl FnOnce(&ffi::K4aApi, &mut std::ffi::c_int) -> (ffi::k4a_result_t, [f32; N]),
    ) -> Result<Option<[f64; N]>, K4aError> {
        let mut valid = 0;
        let (r, out) = call(self.sdk.raw().api(), &mut valid);
        imp::check(r, function, context)?;
        Ok((valid != 0).then(|| out.map(|x| x as f64 * scale)))
    }

    /// `k4a_calibration_2d_to_3d`: pixel `uv` of `source` with depth `depth_mm` (millimetres
    /// along the optical axis, as in a depth image) to a point in `target`'s frame, metres.
    /// `Ok(None)` where the SDK flags the result invalid.
    pub fn point_2d_to_3d(
        &self,
        source: Camera,
        uv: [f64; 2],
        depth_mm: f64,
        target: Camera,
    ) -> Result<Option<[f64; 3]>, K4aError> {
        self.pixel_conversion(
            "k4a_calibration_2d_to_3d",
            ffi::K4aApi::k4a_calibration_2d_to_3d,
            |o: &ffi::k4a_float3_t| {
                // SAFETY: both members of the union are three floats.
                unsafe { o.v }
            },
            (source, uv, depth_mm, target),
            1e-3,
        )
    }

    /// `k4a_calibration_3d_to_2d`: a point in `source`'s frame (metres) to a pixel of `target`.
    /// `Ok(None)` where the SDK flags it invalid (behind the camera, beyond the metric radius);
    /// the pixel may lie outside the image (the SDK does not bound it).
    pub fn point_3d_to_2d(
        &self,
        source: Camera,
        point_m: [f64; 3],
        target: Camera,
    ) -> Result<Option<[f64; 2]>, K4aError> {
        let context = || format!("{point_m:?} m, {source:?} to {target:?}");
        self.convert("k4a_calibration_3d_to_2d", context, 1.0, |api, valid| {
            let mut out = ffi::k4a_float2_t::default();
            // SAFETY: all pointers are to live values of the declared types; both members of
            // the output union are two floats.
            unsafe {
                let r = api.k4a_calibration_3d_to_2d(
                    &self.raw,
                    &imp::float3_m(point_m),
                    imp::camera_type(source),
                    imp::camera_type(target),
                    &mut out,
                    valid,
                );
                (r, out.v)
            }
        })
    }

    /// `k4a_calibration_2d_to_2d`: pixel `uv` of `source` with depth `depth_mm` (millimetres) to
    /// a pixel of `target`; `Ok(None)` where the SDK flags it invalid.
    pub fn point_2d_to_2d(
        &self,
        source: Camera,
        uv: [f64; 2],
        depth_mm: f64,
        target: Camera,
    ) -> Result<Option<[f64; 2]>, K4aError> {
        self.pixel_conversion(
            "k4a_calibration_2d_to_2d",
            ffi::K4aApi::k4a_calibration_2d_to_2d,
            |o: &ffi::k4a_float2_t| {
                // SAFETY: both members of the union are two floats.
                unsafe { o.v }
            },
            (source, uv, depth_mm, target),
            1.0,
        )
    }

    /// The conversions from a pixel with a depth (2d_to_3d, 2d_to_2d), which share a signature.
    #[allow(clippy::type_complexity)]
    fn pixel_conversion<O: Default, const N: usize>(
        &self,
        function: &'static str,
        f: unsafe fn(
            &ffi::K4aApi,
            *const ffi::k4a_calibration_t,
            *const ffi::k4a_float2_t,
            f32,
            ffi::k4a_calibration_type_t,
            ffi::k4a_calibration_type_t,
            *mut O,
            *mut std::ffi::c_int,
        ) -> ffi::k4a_result_t,
        read: impl Fn(&O) -> [f32; N],
        (source, uv, depth_mm, target): (Camera, [f64; 2], f64, Camera),
        scale: f64,
    ) -> Result<Option<[f64; N]>, K4aError> {
        let context = || format!("{uv:?} at {depth_mm} mm, {source:?} to {target:?}");
        self.convert(function, context, scale, |api, valid| {
            let mut out = O::default();
            // SAFETY: all pointers are to live values of the declared types.
            let r = unsafe {
                f(
                    api,
                    &self.raw,
                    &imp::float2(uv),
                    depth_mm as f32,
                    imp::camera_type(source),
                    imp::camera_type(target),
                    &mut out,
                    valid,
                )
            };
            (r, read(&out))
        })
    }
}

/// Stand-ins for a build without the SDK's headers: an [`SdkCalibration`] cannot be made (there
/// is no [`Sdk`] to make it with), so `from_raw` reports why and the rest is unreachable.
#[cfg(k4a_headers_missing)]
impl SdkCalibration {
    /// Always the error that the SDK could not be loaded.
    pub fn from_raw(
        _sdk: &Sdk,
        _raw_json: &[u8],
        _depth: DepthMode,
        _color: ColorResolution,
    ) -> Result<Self, K4aError> {
        Err(K4aError::Load(k4a_sys::LoadError::HeadersMissing {
            searched: k4a_sys::HEADER_SEARCH.to_string(),
        }))
    }
    /// Unreachable.
    pub fn intrinsics(&self, _: Camera) -> Result<Intrinsics, K4aError> {
        match self.never {}
    }
    /// Unreachable.
    pub fn extrinsics(&self, _: Camera, _: Camera) -> RigidTransform {
        match self.never {}
    }
    /// Unreachable.
    pub fn device_calibration(&self) -> Result<DeviceCalibration, K4aError> {
        match self.never {}
    }
    /// Unreachable.
    pub fn point_2d_to_3d(
        &self,
        _: Camera,
        _: [f64; 2],
        _: f64,
        _: Camera,
    ) -> Result<Option<[f64; 3]>, K4aError> {
        match self.never {}
    }
    /// Unreachable.
    pub fn point_3d_to_2d(
        &self,
        _: Camera,
        _: [f64; 3],
        _: Camera,
    ) -> Result<Option<[f64; 2]>, K4aError> {
        match self.never {}
    }
    /// Unreachable.
    pub fn point_2d_to_2d(
        &self,
        _: Camera,
        _: [f64; 2],
        _: f64,
        _: Camera,
    ) -> Result<Option<[f64; 2]>, K4aError> {
        match self.never {}
    }
}

impl SdkCalibration {
    /// The largest distance between holorig's unprojection of the depth camera `k` (these
    /// intrinsics, as holorig reads them from the same blob) and the SDK's
    /// `k4a_calibration_2d_to_3d`, over every `step`-th pixel at 1 m, micrometres. A pixel
    /// that one calls valid and the other not is an error.
    pub fn unprojection_difference_um(&self, k: &Intrinsics, step: u32) -> Result<f64, K4aError> {
        let step = step.max(1) as usize;
        let mut worst: f64 = 0.0;
        for v in (0..k.height).step_by(step) {
            for u in (0..k.width).step_by(step) {
                let uv = [f64::from(u), f64::from(v)];
                let theirs = self.point_2d_to_3d(Camera::Depth, uv, 1000.0, Camera::Depth)?;
                match (k.unproject_depth(uv, 1.0), theirs) {
                    (Some(a), Some(b)) => {
                        worst = worst.max(a.distance(glam::DVec3::from_array(b)) * 1e6);
                    }
                    (None, None) => {}
                    (ours, theirs) => {
                        return Err(K4aError::Disagrees {
                            pixel: uv,
                            ours: ours.map(|p| p.to_array()),
                            theirs,
                        });
                    }
                }
            }
        }
        Ok(worst)
    }
}
