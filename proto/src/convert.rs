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
}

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
    fn missing_intrinsics_is_named() {
        let h = pb::FrameHeader::default();
        assert_eq!(
            h.checked_intrinsics(),
            Err(ProtoError::Missing("header.intrinsics"))
        );
    }
}
