//! `camera.txt`: the intrinsics of a dump, `fx F fy F cx F cy F depth_scale F`
//! (optionally `k1 k2 p1 p2 k3`, and `rolling_shutter_ms F`: the colour
//! camera's row readout time), anything after `(` or `#` a comment.

use std::path::Path;

use semlink_proto::convert::MAX_ROLLING_SHUTTER_S;
use semlink_proto::Intrinsics;

use crate::{RgbdError, RgbdResult};

pub fn read_camera_file(path: &Path) -> RgbdResult<Intrinsics> {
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
    Ok(k)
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
        let k = read_camera_file(&p).unwrap();
        assert_eq!((k.fx, k.cx, k.depth_scale), (585.0, 320.0, 5000.0));
        assert!(k.distortion.is_empty());
        assert_eq!(k.rolling_shutter_s, 0.0);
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
        assert!((read_camera_file(&p).unwrap().rolling_shutter_s - 0.030).abs() < 1e-12);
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
        assert_eq!(read_camera_file(&p).unwrap(), k);
    }
}
