//! Checked conversions between wire messages and the domain values both ends use.
//!
//! Everything that arrives over the wire is untrusted: these conversions are the
//! one place where a malformed header turns into a typed error.

use crate::pb;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProtoError {
    #[error("missing field `{0}`")]
    Missing(&'static str),
    #[error("field `{field}` is invalid: {why}")]
    Invalid { field: &'static str, why: String },
}

/// Pinhole intrinsics with distortion (OpenCV order k1 k2 p1 p2 k3) and depth scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub distortion: Vec<f64>,
    /// Depth units per metre.
    pub depth_scale: f64,
    /// Rolling shutter: seconds from the first row's exposure to the last's
    /// (0: global shutter, or unknown).
    pub rolling_shutter_s: f64,
}

/// The longest rolling-shutter readout a header may declare: a frame's rows
/// read out over more than 0.1 s is no video camera (10 fps at the slowest).
pub const MAX_ROLLING_SHUTTER_S: f64 = 0.1;

/// Kinect v1's colour camera reads its rows out over most of a 33 ms frame.
/// fr1/rpy (TUM strides 1–4, raw and JPEG) tracks with a mean ATE of 2.5 /
/// 2.2 / 2.4 cm at 15 / 25 / 33 ms against 3.9 cm as a global shutter, and
/// overshoots at 40 ms (3.8 cm): any value in 15–33 ms takes most of the gain.
pub const KINECT_V1_ROLLING_SHUTTER_S: f64 = 0.025;

impl Intrinsics {
    /// TUM RGB-D freiburg1 (Kinect v1), as published with the dataset.
    pub fn tum_freiburg1() -> Self {
        Self {
            fx: 517.3,
            fy: 516.5,
            cx: 318.6,
            cy: 255.3,
            distortion: vec![0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
            depth_scale: 5000.0,
            rolling_shutter_s: KINECT_V1_ROLLING_SHUTTER_S,
        }
    }

    /// TUM RGB-D freiburg2 (another Kinect v1), as published with the dataset.
    pub fn tum_freiburg2() -> Self {
        Self {
            fx: 520.9,
            fy: 521.0,
            cx: 325.1,
            cy: 249.7,
            distortion: vec![0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
            depth_scale: 5000.0,
            rolling_shutter_s: KINECT_V1_ROLLING_SHUTTER_S,
        }
    }

    /// TUM RGB-D freiburg3 (an Asus Xtion), as published with the dataset: its
    /// colour images come undistorted. Its readout is not published, and too
    /// long a readout costs more than none (README, localization): none.
    pub fn tum_freiburg3() -> Self {
        Self {
            fx: 535.4,
            fy: 539.2,
            cx: 320.1,
            cy: 247.6,
            distortion: Vec::new(),
            depth_scale: 5000.0,
            rolling_shutter_s: 0.0,
        }
    }
}

impl From<&Intrinsics> for pb::CameraIntrinsics {
    fn from(k: &Intrinsics) -> Self {
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: k.distortion.clone(),
            depth_scale: k.depth_scale,
            rolling_shutter_s: k.rolling_shutter_s,
        }
    }
}

impl TryFrom<&pb::CameraIntrinsics> for Intrinsics {
    type Error = ProtoError;

    fn try_from(k: &pb::CameraIntrinsics) -> Result<Self, ProtoError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(ProtoError::Invalid {
                    field,
                    why: format!("must be finite and > 0, got {v}"),
                })
            }
        };
        if k.distortion.len() > 14 || k.distortion.iter().any(|d| !d.is_finite()) {
            return Err(ProtoError::Invalid {
                field: "intrinsics.distortion",
                why: format!(
                    "expected up to 14 finite coefficients, got {:?}",
                    k.distortion
                ),
            });
        }
        Ok(Self {
            fx: positive("intrinsics.fx", k.fx)?,
            fy: positive("intrinsics.fy", k.fy)?,
            cx: finite("intrinsics.cx", k.cx)?,
            cy: finite("intrinsics.cy", k.cy)?,
            distortion: k.distortion.clone(),
            depth_scale: positive("intrinsics.depth_scale", k.depth_scale)?,
            rolling_shutter_s: readout("intrinsics.rolling_shutter_s", k.rolling_shutter_s)?,
        })
    }
}

fn readout(field: &'static str, v: f64) -> Result<f64, ProtoError> {
    if (0.0..=MAX_ROLLING_SHUTTER_S).contains(&v) {
        Ok(v)
    } else {
        Err(ProtoError::Invalid {
            field,
            why: format!("must be 0 ..= {MAX_ROLLING_SHUTTER_S} s, got {v}"),
        })
    }
}

fn finite(field: &'static str, v: f64) -> Result<f64, ProtoError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ProtoError::Invalid {
            field,
            why: format!("must be finite, got {v}"),
        })
    }
}

impl pb::FrameHeader {
    /// The header's intrinsics, validated.
    pub fn checked_intrinsics(&self) -> Result<Intrinsics, ProtoError> {
        let k = self
            .intrinsics
            .as_ref()
            .ok_or(ProtoError::Missing("header.intrinsics"))?;
        Intrinsics::try_from(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_round_trip() {
        let k = Intrinsics::tum_freiburg1();
        let wire = pb::CameraIntrinsics::from(&k);
        assert_eq!(Intrinsics::try_from(&wire), Ok(k));
    }

    #[test]
    fn rejects_bad_focal_length() {
        let mut wire = pb::CameraIntrinsics::from(&Intrinsics::tum_freiburg1());
        wire.fx = f64::NAN;
        let err = Intrinsics::try_from(&wire).unwrap_err();
        assert!(err.to_string().contains("intrinsics.fx"), "{err}");
    }

    #[test]
    fn a_rolling_shutter_is_a_readout_time_within_its_limit() {
        let mut wire = pb::CameraIntrinsics::from(&Intrinsics::tum_freiburg1());
        // A header from before the field: a global shutter.
        wire.rolling_shutter_s = 0.0;
        assert_eq!(
            Intrinsics::try_from(&wire).map(|k| k.rolling_shutter_s),
            Ok(0.0)
        );
        for bad in [-0.001, f64::NAN, f64::INFINITY, 2.0 * MAX_ROLLING_SHUTTER_S] {
            wire.rolling_shutter_s = bad;
            let err = Intrinsics::try_from(&wire).unwrap_err();
            assert!(
                err.to_string().contains("rolling_shutter_s"),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn missing_intrinsics_is_named() {
        let h = pb::FrameHeader::default();
        assert_eq!(
            h.checked_intrinsics(),
            Err(ProtoError::Missing("header.intrinsics"))
        );
    }
}
