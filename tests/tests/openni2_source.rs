//! The OpenNI2 source on a real `.oni` recording and on a live (synthetic)
//! device, through the agent binary (`record --config` → TUM dump). The
//! recording comes from `tests/openni2/make-oni.sh`, whose driver draws a known
//! pattern (see tests/openni2/README.md); `scripts/test` makes it, sets
//! `SEMLINK_ONI` and `SEMLINK_REQUIRE_ONI=1` (skip → failure).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::bin;
use semlink_rgbd::tum::TumDump;

fn oni() -> Option<PathBuf> {
    let path = std::env::var_os("SEMLINK_ONI").map(PathBuf::from);
    let found = path.filter(|p| p.is_file());
    if found.is_none() {
        assert!(
            std::env::var_os("SEMLINK_REQUIRE_ONI").is_none_or(|v| v != "1"),
            "SEMLINK_REQUIRE_ONI=1 but SEMLINK_ONI does not name a recording"
        );
        eprintln!(
            "SKIPPED: no .oni recording (run tests/openni2/make-oni.sh DIR and set SEMLINK_ONI)"
        );
    }
    found
}

fn record(work: &Path, device: &str, frames: Option<usize>) -> TumDump {
    let cfg = work.join("oni.toml");
    std::fs::write(
        &cfg,
        format!("[source]\nkind = \"openni2\"\ndevice = \"{device}\"\nwidth = 320\nheight = 240\n"),
    )
    .expect("write config");
    let out = work.join("recorded");
    let mut cmd = Command::new(bin("semlink-edge"));
    cmd.args(["record", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&out);
    if let Some(n) = frames {
        cmd.args(["--frames", &n.to_string()]);
    }
    let res = cmd.output().expect("run semlink-edge");
    assert!(
        res.status.success(),
        "record failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    TumDump::open(&out).expect("recorded dump")
}

/// Checks frame `i` of the dump against the driver's pattern for index `k`.
fn assert_pattern(dump: &TumDump, i: usize, k: u32) {
    let f = dump.load(i).expect("frame");
    assert_eq!(f.rgb.dimensions(), (320, 240));
    for (x, y) in [(0u32, 0u32), (1, 0), (319, 239), (100, 57)] {
        let want = [
            ((x + k) % 256) as u8,
            ((y + 2 * k) % 256) as u8,
            ((k * 10) % 256) as u8,
        ];
        assert_eq!(
            f.rgb.get_pixel(x, y).0,
            want,
            "colour frame {i} at ({x},{y})"
        );
        let d = if (x + y) % 17 == 0 {
            0
        } else {
            500 + 10 * k + x
        };
        assert_eq!(
            u32::from(f.depth.get_pixel(x, y).0[0]),
            d,
            "depth frame {i} at ({x},{y})"
        );
    }
}

#[test]
fn oni_recording_plays_back_every_frame_with_its_timestamps() {
    let Some(oni) = oni() else {
        return;
    };
    let work = tempfile::tempdir().expect("tempdir");
    let dump = record(work.path(), oni.to_str().expect("utf-8"), None);
    let n = dump.len();
    assert!(n >= 30, "only {n} frames played");
    for i in 0..n {
        assert_pattern(&dump, i, i as u32 + 1);
    }
    // Recorded at 30 Hz: the stamps keep the device clock's spacing.
    let stamps = dump.associated_stamps();
    for w in stamps.windows(2) {
        let dt = w[1].0 - w[0].0;
        assert!(
            (33_300_000..=33_400_000).contains(&dt),
            "colour step {dt} ns"
        );
    }
    let k = dump
        .intrinsics()
        .expect("intrinsics from the field of view");
    assert!(
        (k.fx - 160.0 / (1.0225f64 / 2.0).tan()).abs() < 0.5,
        "fx {}",
        k.fx
    );
    assert_eq!(k.depth_scale, 1000.0);
}

#[test]
fn live_synthetic_device_streams_registered_colour_and_depth() {
    if oni().is_none() {
        return;
    }
    let work = tempfile::tempdir().expect("tempdir");
    let dump = record(work.path(), "semlink://synthetic", Some(10));
    assert_eq!(dump.len(), 10);
    for i in 0..10 {
        let f = dump.load(i).expect("frame");
        // Live frames may start at any index; colour and depth of one pair agree.
        let k = u32::from(f.rgb.get_pixel(0, 0).0[0]);
        assert_pattern(&dump, i, k);
    }
}
