//! Which colour camera a dump's frames are registered from before they are
//! tracked: the one its camera file declares, or, where it declares none, one
//! estimated from its own frames when that lines depth and colour up clearly
//! better than taking them as registered (7-Scenes' Kinect: 2x; see
//! `MIN_REGISTRATION_GAIN`).

use std::path::{Path, PathBuf};

use serde::Serialize;

use semlink_rgbd::registration::{estimate_colour_camera, ColourCamera};
use semlink_rgbd::tum::TumDump;

use crate::{CloudError, CloudResult};

/// Frames the estimate looks at, spread over the whole dump.
pub const REGISTRATION_FRAMES: usize = 20;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ColourRegistration {
    /// The camera file's colour camera; where it has none, one estimated from the
    /// frames, used if it lines depth edges up with colour edges at least
    /// `MIN_REGISTRATION_GAIN` times better.
    #[default]
    Auto,
    /// The frames as they are, depth taken as registered to colour.
    Off,
}

/// What registration a run used, for its report.
#[derive(Debug, Clone, Serialize)]
pub struct RegistrationReport {
    /// `camera file` or `estimated`.
    pub source: &'static str,
    /// Whether the frames were registered (an estimate may not pay).
    pub applied: bool,
    pub colour_fx: f64,
    pub colour_fy: f64,
    pub colour_cx: f64,
    pub colour_cy: f64,
    pub colour_offset_m: [f64; 3],
    /// Estimated only: how many times better the edges line up registered.
    pub alignment_gain: Option<f64>,
}

impl RegistrationReport {
    fn new(source: &'static str, applied: bool, c: &ColourCamera, gain: Option<f64>) -> Self {
        Self {
            source,
            applied,
            colour_fx: c.fx,
            colour_fy: c.fy,
            colour_cx: c.cx,
            colour_cy: c.cy,
            colour_offset_m: c.offset_m,
            alignment_gain: gain,
        }
    }
}

/// The camera a dump is read with: `track --camera FILE --colour-registration MODE`.
#[derive(Debug, Clone, Default)]
pub struct DumpCamera {
    /// A camera file instead of the dump's own `camera.txt`.
    pub file: Option<PathBuf>,
    pub registration: ColourRegistration,
}

/// Opens the dump at `dir` with `camera`'s file and registration.
pub fn open_dump(
    dir: &Path,
    camera: &DumpCamera,
) -> CloudResult<(TumDump, Option<RegistrationReport>)> {
    let internal = |e: semlink_rgbd::RgbdError| CloudError::Internal(e.to_string());
    let mut dump = TumDump::open(dir).map_err(internal)?;
    if let Some(file) = &camera.file {
        dump = dump.with_camera_file(file).map_err(internal)?;
    }
    let report = choose_registration(&mut dump, camera.registration)?;
    Ok((dump, report))
}

/// Sets `dump` up to register its frames as `mode` says; `None` where there was
/// nothing to register from (no colour camera declared and too few depth edges to
/// estimate one, or `Off`).
pub fn choose_registration(
    dump: &mut TumDump,
    mode: ColourRegistration,
) -> CloudResult<Option<RegistrationReport>> {
    if mode == ColourRegistration::Off {
        dump.set_colour_camera(None);
        return Ok(None);
    }
    if let Some(c) = dump.colour_camera() {
        return Ok(Some(RegistrationReport::new("camera file", true, c, None)));
    }
    let Some(k) = dump.intrinsics().cloned() else {
        return Ok(None);
    };
    if !k.distortion.is_empty() || dump.is_empty() {
        // A distorted camera's depth (TUM's) is published registered.
        return Ok(None);
    }
    let (n, count) = (dump.len(), REGISTRATION_FRAMES.min(dump.len()));
    // A frame that does not load is left out here: tracking reports it as lost.
    let frames: Vec<_> = (0..count)
        .map(|i| i * n / count)
        .filter_map(|i| match dump.load(i) {
            Ok(f) => Some((f.rgb, f.depth)),
            Err(why) => {
                tracing::debug!(frame = i, %why, "left out of the registration estimate");
                None
            }
        })
        .collect();
    let estimate = match estimate_colour_camera(&frames, &k) {
        Ok(e) => e,
        Err(why) => {
            tracing::warn!(%why, "colour registration not estimated; depth taken as registered");
            return Ok(None);
        }
    };
    let applied = estimate.worth_registering();
    tracing::info!(
        gain = estimate.gain(),
        applied,
        fx = estimate.colour.fx,
        cx = estimate.colour.cx,
        cy = estimate.colour.cy,
        offset_m = ?estimate.colour.offset_m,
        "colour camera estimated from the dump's depth and colour edges"
    );
    if applied {
        dump.set_colour_camera(Some(estimate.colour));
    }
    Ok(Some(RegistrationReport::new(
        "estimated",
        applied,
        &estimate.colour,
        Some(estimate.gain()),
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> TumDump {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tum_fr1_rpy_5");
        TumDump::open(dir).expect("fixture")
    }

    fn with_camera(text: &str) -> (TumDump, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("camera.txt");
        std::fs::write(&file, text).unwrap();
        (fixture().with_camera_file(&file).expect("camera file"), dir)
    }

    const UNDISTORTED: &str = "fx 517.3 fy 516.5 cx 318.6 cy 255.3 depth_scale 5000";

    #[test]
    fn a_declared_colour_camera_registers_and_off_leaves_the_frames_as_they_are() {
        let original = fixture().load(0).unwrap().rgb;
        let (mut dump, _dir) = with_camera(&format!(
            "{UNDISTORTED} colour_fx 470 colour_fy 470 colour_cx 320 colour_cy 250 colour_offset_x_m -0.03\n"
        ));
        let report = choose_registration(&mut dump, ColourRegistration::Auto)
            .unwrap()
            .expect("declared");
        assert_eq!((report.source, report.applied), ("camera file", true));
        assert_ne!(dump.load(0).unwrap().rgb, original, "registered");
        assert!(choose_registration(&mut dump, ColourRegistration::Off)
            .unwrap()
            .is_none());
        assert_eq!(dump.load(0).unwrap().rgb, original, "off");
    }

    #[test]
    fn a_frame_that_does_not_load_is_left_out_of_the_estimate() {
        let dir = tempfile::tempdir().unwrap();
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tum_fr1_rpy_5");
        for list in ["rgb.txt", "depth.txt", "groundtruth.txt"] {
            std::fs::copy(src.join(list), dir.path().join(list)).unwrap();
        }
        for sub in ["rgb", "depth"] {
            std::fs::create_dir(dir.path().join(sub)).unwrap();
            for f in std::fs::read_dir(src.join(sub)).unwrap() {
                let f = f.unwrap().path();
                std::fs::copy(&f, dir.path().join(sub).join(f.file_name().unwrap())).unwrap();
            }
        }
        std::fs::write(dir.path().join("camera.txt"), format!("{UNDISTORTED}\n")).unwrap();
        let mut dump = TumDump::open(dir.path()).unwrap();
        std::fs::write(
            dir.path().join(&dump.rgb_entries()[0].file),
            b"not an image",
        )
        .unwrap();
        assert!(dump.load(0).is_err());
        let report = choose_registration(&mut dump, ColourRegistration::Auto).unwrap();
        assert!(report.is_none_or(|r| !r.applied));
    }

    #[test]
    fn registered_frames_are_not_registered_again() {
        // TUM publishes its depth registered: distorted, it is not even estimated;
        // taken as a pinhole, the estimate must find nothing worth registering.
        let mut dump = fixture();
        assert!(choose_registration(&mut dump, ColourRegistration::Auto)
            .unwrap()
            .is_none());
        let (mut dump, _dir) = with_camera(&format!("{UNDISTORTED}\n"));
        if let Some(r) = choose_registration(&mut dump, ColourRegistration::Auto).unwrap() {
            assert!(
                !r.applied,
                "gain {:?} on registered frames",
                r.alignment_gain
            );
        }
        assert!(dump.colour_camera().is_none());
    }
}
