//! The robot's binary: the static aarch64 build (`cross/build-edge.sh`) run
//! under `qemu-aarch64-static` against a local cloud process, so that the
//! cross build cannot rot. `scripts/test` builds it and sets
//! `SEMLINK_REQUIRE_AARCH64=1`, which turns a missing binary or qemu into a
//! failure instead of a skip.

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::{fixture, token_file, Cloud};

fn required() -> bool {
    std::env::var_os("SEMLINK_REQUIRE_AARCH64").is_some_and(|v| v == "1")
}

fn aarch64_binary() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("SEMLINK_EDGE_AARCH64").map(PathBuf::from),
        Some(common::repo_root().join("target/aarch64-unknown-linux-musl/release/semlink-edge")),
    ];
    candidates.into_iter().flatten().find(|p| p.is_file())
}

fn qemu() -> Option<PathBuf> {
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("qemu-aarch64-static"))
        .find(|p| p.is_file())
}

fn setup() -> Option<(PathBuf, PathBuf)> {
    match (aarch64_binary(), qemu()) {
        (Some(b), Some(q)) => Some((b, q)),
        (b, q) => {
            let why = format!(
                "aarch64 binary {}, qemu-aarch64-static {} (run cross/build-edge.sh)",
                if b.is_some() { "found" } else { "missing" },
                if q.is_some() { "found" } else { "missing" }
            );
            assert!(!required(), "SEMLINK_REQUIRE_AARCH64=1 but {why}");
            eprintln!("SKIPPED: {why}");
            None
        }
    }
}

/// A Cortex-A57, the TX2's big core.
fn under_qemu(qemu: &PathBuf, bin: &PathBuf, args: &[&str]) -> std::process::Output {
    Command::new(qemu)
        .args(["-cpu", "cortex-a57"])
        .arg(bin)
        .args(args)
        .output()
        .expect("run qemu-aarch64-static")
}

#[test]
fn static_aarch64_edge_streams_to_a_local_cloud_under_qemu() {
    let Some((bin, qemu)) = setup() else {
        return;
    };
    let file = Command::new("file").arg("-b").arg(&bin).output();
    if let Ok(file) = file {
        let info = String::from_utf8_lossy(&file.stdout);
        assert!(info.contains("ARM aarch64"), "{info}");
        assert!(info.contains("statically linked"), "{info}");
    }
    let work = tempfile::tempdir().expect("tempdir");
    let mut cloud = Cloud::start(work.path());
    let token = token_file(work.path());
    // The agent under qemu streams the fixture with `codec` as run `run_id`:
    // every frame acknowledged, none rejected.
    let url = cloud.url();
    let stream = |codec: &str, run_id: &str| {
        let out = under_qemu(
            &qemu,
            &bin,
            &[
                "stream",
                "--dump",
                fixture().to_str().expect("utf-8"),
                "--cloud",
                &url,
                "--token-file",
                token.to_str().expect("utf-8"),
                "--codec",
                codec,
                "--pace",
                "fast",
                "--robot-id",
                "tx2",
                "--run-id",
                run_id,
                "--json",
            ],
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "aarch64 edge with {codec} failed: {}\n{stdout}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: serde_json::Value = serde_json::from_str(stdout.trim()).expect("summary JSON");
        assert_eq!(s["frames_acked"], 5, "{codec}: {s}");
        assert_eq!(s["frames_rejected"], 0, "{codec}: {s}");
    };
    stream("jpeg", "64");
    cloud.assert_alive();
    // What the robot sent is what the cloud wrote, depth bit-exact.
    let written =
        semlink_rgbd::tum::TumDump::open(cloud.out.join("tx2/run-64")).expect("cloud dump");
    let sent = semlink_rgbd::tum::TumDump::open(fixture()).expect("fixture");
    assert_eq!(written.len(), sent.len());
    for i in 0..sent.len() {
        let (a, b) = (
            sent.load(i).expect("frame"),
            written.load(i).expect("frame"),
        );
        assert_eq!(a.depth, b.depth, "frame {i}");
    }
    // H.264 colour (OpenH264 is C++: the static musl build links libstdc++ too).
    stream("h264", "65");
    let written =
        semlink_rgbd::tum::TumDump::open(cloud.out.join("tx2/run-65")).expect("cloud dump");
    assert_eq!(written.len(), sent.len());
    for i in 0..sent.len() {
        let (a, b) = (
            sent.load(i).expect("frame"),
            written.load(i).expect("frame"),
        );
        let p = semlink_rgbd::quality::psnr_db(&a.rgb, &b.rgb).unwrap_or(0.0);
        assert!(p > 28.0, "frame {i}: H.264 from aarch64 at {p:.1} dB");
    }
    cloud.assert_alive();
    // For the record: encode cost on an emulated Cortex-A57 (qemu is slower than the real core).
    let bench = under_qemu(
        &qemu,
        &bin,
        &[
            "bench",
            "--dump",
            fixture().to_str().expect("utf-8"),
            "--json",
        ],
    );
    assert!(bench.status.success());
    let b: serde_json::Value = serde_json::from_slice(&bench.stdout).expect("bench JSON");
    eprintln!(
        "aarch64 under qemu: jpeg-q90 encode {:.1} ms, h264-qp30 encode {:.1} ms, palette-rc encode {:.1} ms per 640x480 frame; binary {} bytes",
        b["color"]["jpeg-q90"]["encode_ms"].as_f64().unwrap_or(f64::NAN),
        b["color"]["h264-qp30-g30"]["encode_ms"].as_f64().unwrap_or(f64::NAN),
        b["depth"]["palette-rc"]["encode_ms"].as_f64().unwrap_or(f64::NAN),
        std::fs::metadata(&bin).map(|m| m.len()).unwrap_or(0)
    );
}

/// The glibc build with OpenNI2 (`cross/build-edge.sh --openni2`): it loads
/// the arm64 libOpenNI2 and runs, under qemu with Debian's arm64 sysroot, and
/// asks for no glibc newer than JetPack 4's 2.27.
#[test]
fn glibc_openni2_build_loads_and_runs_under_qemu() {
    let bin = common::repo_root().join("target/aarch64-unknown-linux-gnu/release/semlink-edge");
    let sysroot = PathBuf::from("/usr/aarch64-linux-gnu");
    let (Some(qemu), true, true) = (qemu(), bin.is_file(), sysroot.is_dir()) else {
        assert!(
            !required(),
            "SEMLINK_REQUIRE_AARCH64=1 but {} or qemu or {} is missing (run cross/build-edge.sh --openni2)",
            bin.display(),
            sysroot.display()
        );
        eprintln!("SKIPPED: no glibc aarch64 build (cross/build-edge.sh --openni2)");
        return;
    };
    let symbols = Command::new("aarch64-linux-gnu-objdump")
        .arg("-T")
        .arg(&bin)
        .output();
    if let Ok(symbols) = symbols {
        let text = String::from_utf8_lossy(&symbols.stdout);
        let newest = text
            .split(|c: char| c.is_whitespace() || c == '(' || c == ')')
            .filter_map(|w| w.strip_prefix("GLIBC_"))
            .filter_map(|v| {
                let mut it = v.split('.').map(|p| p.parse::<u32>().ok());
                Some((it.next()??, it.next().flatten().unwrap_or(0)))
            })
            .max();
        assert!(
            newest.is_some_and(|v| v <= (2, 27)),
            "needs glibc {newest:?}"
        );
    }
    let out = Command::new(qemu)
        .args(["-cpu", "cortex-a57", "-L"])
        .arg(&sysroot)
        .arg(&bin)
        .args(["bench", "--frames", "1", "--json", "--dump"])
        .arg(fixture())
        .output()
        .expect("run qemu");
    assert!(
        out.status.success(),
        "glibc aarch64 edge failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let b: serde_json::Value = serde_json::from_slice(&out.stdout).expect("bench JSON");
    assert_eq!(b["frames"], 1);
}
