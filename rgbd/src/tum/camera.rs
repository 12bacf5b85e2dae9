//! `camera.txt`: the intrinsics of a dump, `fx F fy F cx F cy F depth_scale F`
//! (optionally `k1 k2 p1 p2 k3`, and `rolling_shutter_ms F`: the colour
//! camera's row readout time), anything after `(` or `#` a comment. A camera
//! whose depth is not registered to colour gives these for its depth camera and
//! adds its colour camera's `colour_fx colour_fy colour_cx colour_cy` (all four)
//! and `colour_offset_x_m colour_offset_y_m colour_offset_z_m` (0 if left out;
//! see [`ColourCamera::offset_m`]): its frames are registered as they load.

use std::path::Path;

use semlink_proto::convert::MAX_ROLLING_SHUTTER_S;
use semlink_proto::Intrinsics;

use crate::registration::{ColourCamera, MAX_COLOUR_OFFSET_M};
use crate::{RgbdError, RgbdResult};

/// What a `camera.txt` declares.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFile {
    /// The camera the frames are in: the depth camera where `colour` is given.
    pub intrinsics: Intrinsics,
    /// The colour camera, where depth is not registered to it.
    pub colour: Option<ColourCamera>,
}

const COLOUR_KEYS: [&str; 7] = [
    "colour_fx",
    "colour_fy",
    "colour_cx",
    "colour_cy",
    "colour_offset_x_m",
    "colour_offset_y_m",
    "colour_offset_z_m",
];

pub fn read_camera_file(path: &Path) -> RgbdResult<CameraFile> {
    let text = std::fs::read_to_string(path).map_err(|e| RgbdError::io(path, e))?;
    let body = text.split(['(', '#']).next().unwrap_or_default();
    let err = |why: String| RgbdError::Parse {
        path: path.to_path_buf(),
        line: 1,
        why,
    };
    let tokens: Vec<&str> = body.split_whitespace().collect();
    if !tokens.len().is_multiple_of(2) {
        return Err(err("expected `name value` pairs".into()));
    }
    let mut k = Intrinsics {
        fx: 0.0,
        fy: 0.0,
        cx: 0.0,
        cy: 0.0,
        distortion: Vec::new(),
        depth_scale: 5000.0,
        rolling_shutter_s: 0.0,
    };
    let mut dist = [0.0f64; 5];
    let mut has_dist = false;
    let mut colour: [Option<f64>; 7] = [None; 7];
    for pair in tokens.chunks(2) {
        let v: f64 = pair[1]
            .parse()
            .map_err(|_| err(format!("bad number `{}` for `{}`", pair[1], pair[0])))?;
        match pair[0] {
            "fx" => k.fx = v,
            "fy" => k.fy = v,
            "cx" => k.cx = v,
            "cy" => k.cy = v,
            "depth_scale" => k.depth_scale = v,
            "rolling_shutter_ms" => k.rolling_shutter_s = v / 1000.0,
            name => {
                if let Some(slot) = COLOUR_KEYS.iter().position(|n| *n == name) {
                    colour[slot] = Some(v);
                    continue;
                }
                let slot = ["k1", "k2", "p1", "p2", "k3"]
                    .iter()
                    .position(|n| *n == name)
                    .ok_or_else(|| err(format!("unknown key `{name}`")))?;
                dist[slot] = v;
                has_dist = true;
            }
        }
    }
    if has_dist {
        k.distortion = dist.to_vec();
    }
    if !(k.fx > 0.0 && k.fy > 0.0 && k.depth_scale > 0.0) {
        return Err(err("fx, fy and depth_scale must be given and > 0".into()));
    }
    if !(0.0..=MAX_ROLLING_SHUTTER_S).contains(&k.rolling_shutter_s) {
        return Err(err(format!(
            "rolling_shutter_ms must be 0 ..= {} ms",
            MAX_ROLLING_SHUTTER_S * 1e3
        )));
    }
    let colour = colour_camera(&colour, has_dist).map_err(err)?;
    Ok(CameraFile {
        intrinsics: k,
        colour,
    })
}

fn colour_camera(keys: &[Option<f64>; 7], distorted: bool) -> Result<Option<ColourCamera>, String> {
    if keys.iter().all(Option::is_none) {
        return Ok(None);
    }
    let [Some(fx), Some(fy), Some(cx), Some(cy)] = [keys[0], keys[1], keys[2], keys[3]] else {
        return Err("colour_fx, colour_fy, colour_cx and colour_cy go together".into());
    };
    if distorted {
        // Registration takes the depth camera's rays as a pinhole's.
        return Err("a depth camera with lens distortion cannot be registered to colour".into());
    }
    let offset_m = [keys[4], keys[5], keys[6]].map(|o| o.unwrap_or(0.0));
    if !(fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite()) {
        return Err("colour_fx and colour_fy must be > 0".into());
    }
    if !offset_m.iter().all(|o| o.abs() <= MAX_COLOUR_OFFSET_M) {
        return Err(format!(
            "colour_offset_*_m must be within ±{MAX_COLOUR_OFFSET_M} m"
        ));
    }
    Ok(Some(ColourCamera {
        fx,
        fy,
        cx,
        cy,
        offset_m,
    }))
}

/// The keys [`read_camera_file`] reads for a colour camera.
pub fn colour_camera_text(c: &ColourCamera) -> String {
    let values = [
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.offset_m[0],
        c.offset_m[1],
        c.offset_m[2],
    ];
    COLOUR_KEYS
        .iter()
        .zip(values)
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Writes what [`read_camera_file`] reads.
pub(crate) fn camera_file_text(k: &Intrinsics) -> String {
    let mut s = format!(
        "fx {} fy {} cx {} cy {} depth_scale {}",
        k.fx, k.fy, k.cx, k.cy, k.depth_scale
    );
    for (name, v) in ["k1", "k2", "p1", "p2", "k3"].iter().zip(&k.distortion) {
        s.push_str(&format!(" {name} {v}"));
    }
    if k.rolling_shutter_s > 0.0 {
        s.push_str(&format!(
            " rolling_shutter_ms {}",
            k.rolling_shutter_s * 1e3
        ));
    }
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_7scenes_camera_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.txt");
        std::fs::write(&p, "fx 585.0 fy 585.0 cx 320.0 cy 240.0 depth_scale 5000 (intrinsics from x; not registered)\n").unwrap();
        let file = read_camera_file(&p).unwrap();
        let k = &file.intrinsics;
        assert_eq!((k.fx, k.cx, k.depth_scale), (585.0, 320.0, 5000.0));
        assert!(k.distortion.is_empty());
        assert_eq!(k.rolling_shutter_s, 0.0);
        assert_eq!(
            file.colour, None,
            "registered unless a colour camera is given"
        );
    }

    #[test]
    fn reads_a_colour_camera_and_refuses_half_of_one() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.txt");
        let depth = "fx 585 fy 585 cx 320 cy 240 depth_scale 5000";
        let colour = ColourCamera {
            fx: 526.0,
            fy: 526.0,
            cx: 323.0,
            cy: 236.5,
            offset_m: [-0.032, 0.005, 0.0],
        };
        std::fs::write(&p, format!("{depth} {}\n", colour_camera_text(&colour))).unwrap();
        assert_eq!(read_camera_file(&p).unwrap().colour, Some(colour));
        for bad in [
            "colour_fx 526 colour_fy 526 colour_cx 323",
            "colour_fx 526 colour_fy 526 colour_cx 323 colour_cy 236 colour_offset_x_m 0.5",
            "colour_fx -1 colour_fy 526 colour_cx 323 colour_cy 236",
            "colour_fx 526 colour_fy 526 colour_cx 323 colour_cy 236 k1 0.1",
        ] {
            std::fs::write(&p, format!("{depth} {bad}\n")).unwrap();
            let err = read_camera_file(&p).expect_err(bad).to_string();
            assert!(
                err.contains("colour") || err.contains("distortion"),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn reads_a_rolling_shutter_and_refuses_one_beyond_the_limit() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.txt");
        std::fs::write(
            &p,
            "fx 525 fy 525 cx 319.5 cy 239.5 depth_scale 1000 rolling_shutter_ms 30\n",
        )
        .unwrap();
        let readout = read_camera_file(&p).unwrap().intrinsics.rolling_shutter_s;
        assert!((readout - 0.030).abs() < 1e-12);
        std::fs::write(
            &p,
            "fx 525 fy 525 cx 319.5 cy 239.5 depth_scale 1000 rolling_shutter_ms 500\n",
        )
        .unwrap();
        let err = read_camera_file(&p).unwrap_err().to_string();
        assert!(err.contains("rolling_shutter_ms"), "{err}");
    }

    #[test]
    fn round_trips_with_distortion() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("camera.txt");
        let k = Intrinsics::tum_freiburg1();
        std::fs::write(&p, camera_file_text(&k)).unwrap();
        assert_eq!(read_camera_file(&p).unwrap().intrinsics, k);
    }
}
