//! The agent as a service: `run --config` with the model fetched from the
//! cloud and checked, systemd's notify protocol (READY, WATCHDOG, STOPPING on
//! a real datagram socket) and a graceful stop on SIGTERM.

mod common;

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{bin, fixture, token_file, Cloud};
use semlink_proto::manifest::ModelManifest;
use semlink_rgbd::tum::{TumDump, TumDumpWriter};

/// A model directory as `semlink-cloud serve --models` reads it.
fn publish_model(models: &Path, id: &str, bytes: &[u8]) -> ModelManifest {
    let dir = models.join(id);
    std::fs::create_dir_all(&dir).expect("mkdir");
    let m = ModelManifest::describe(id, "encoder.onnx", bytes);
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_vec(&m).expect("json"),
    )
    .expect("write manifest");
    std::fs::write(dir.join("encoder.onnx"), bytes).expect("write model");
    m
}

fn write_config(work: &Path, cloud: &Cloud, dump: &Path, extra: &str) -> PathBuf {
    let path = work.join("edge.toml");
    let text = format!(
        r#"robot_id = "svc"
[cloud]
url = "{url}"
token_credential = ""
token_file = "{token}"
[source]
dump = "{dump}"
pace = "fast"
[model]
cache_dir = "{cache}"
{extra}
"#,
        url = cloud.url(),
        token = token_file(work).display(),
        dump = dump.display(),
        cache = work.join("models-cache").display(),
    );
    std::fs::write(&path, text).expect("write config");
    path
}

fn run(config: &Path) -> std::process::Output {
    Command::new(bin("semlink-edge"))
        .args(["run", "--json", "--config"])
        .arg(config)
        .output()
        .expect("run semlink-edge")
}

fn summary(out: &std::process::Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "edge failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("summary JSON")
}

#[test]
fn run_fetches_the_model_checks_it_and_keeps_the_last_good_one() {
    let work = tempfile::tempdir().expect("tempdir");
    let models = work.path().join("published");
    let weights: Vec<u8> = (0..100_000u32).map(|i| (i * 7 % 251) as u8).collect();
    let m = publish_model(&models, "enc-test", &weights);
    let cloud = Cloud::start_with(
        work.path(),
        &["--models", models.to_str().expect("utf-8 path")],
    );
    let cfg = write_config(work.path(), &cloud, &fixture(), "id = \"enc-test\"");
    let cached = work.path().join("models-cache/enc-test/encoder.onnx");

    // 1. Fetched, verified, kept; the stream goes through.
    let s = summary(&run(&cfg));
    assert_eq!(s["frames_acked"], 5);
    assert_eq!(std::fs::read(&cached).expect("cached model"), weights);

    // 2. A new model is published but its file goes bad on the server: the
    //    cloud refuses to serve it, the edge says so and runs on the last
    //    good model from its cache.
    publish_model(&models, "enc-test", b"new weights");
    std::fs::write(models.join("enc-test/encoder.onnx"), b"new weightz").expect("tamper");
    let out = run(&cfg);
    let s = summary(&out);
    assert_eq!(s["frames_acked"], 5);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("last good one on disk"), "{log}");
    assert!(
        log.contains("origin=\"cache\"") || log.contains("origin=cache"),
        "{log}"
    );

    // 3. A pin that differs from the model: refused, naming both hashes, nothing sent.
    let pin = "ab".repeat(32);
    let cfg = write_config(
        work.path(),
        &cloud,
        &fixture(),
        &format!("id = \"enc-test\"\nsha256 = \"{pin}\""),
    );
    let out = run(&cfg);
    assert!(!out.status.success());
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(
        log.contains(&pin) && log.contains(&m.encoder_sha256),
        "{log}"
    );

    // 4. An unknown model with nothing cached: refused with the cloud's answer.
    let cfg = write_config(work.path(), &cloud, &fixture(), "id = \"nope\"");
    let out = run(&cfg);
    assert!(!out.status.success());
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("404"), "{log}");
}

#[test]
fn bad_config_files_are_named_not_panicked_on() {
    let work = tempfile::tempdir().expect("tempdir");
    let cfg = work.path().join("edge.toml");
    std::fs::write(
        &cfg,
        "[source]\nkind = \"dump\"\ndump = \"/x\"\n[uplink]\nwindw = 3\n",
    )
    .expect("write");
    let out = Command::new(bin("semlink-edge"))
        .args(["config", "--check"])
        .arg(&cfg)
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("windw") && err.contains("edge.toml"), "{err}");
    // The printed defaults are the documented file, and they check.
    let out = Command::new(bin("semlink-edge"))
        .arg("config")
        .output()
        .expect("run");
    assert!(out.status.success());
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        std::fs::read_to_string(common::repo_root().join("deploy/edge.toml")).expect("read")
    );
}

/// The 5 fixture frames repeated to `n` frames at 30 Hz (for a stream that
/// lasts long enough to be stopped half-way).
fn long_dump(dir: &Path, n: usize) -> PathBuf {
    let src = TumDump::open(fixture()).expect("fixture");
    let out = dir.join("long");
    let mut w = TumDumpWriter::create(&out, src.intrinsics(), "repeated fixture").expect("writer");
    for i in 0..n {
        let mut f = src.load(i % src.len()).expect("frame");
        let t = 1_305_031_102_000_000_000 + i as u64 * 33_333_333;
        f.rgb_stamp_ns = t;
        f.depth_stamp_ns = t + 1_000_000;
        w.write(&f).expect("write frame");
    }
    out
}

#[test]
fn systemd_sees_ready_watchdog_and_a_clean_stop() {
    let work = tempfile::tempdir().expect("tempdir");
    let cloud = Cloud::start(work.path());
    let dump = long_dump(work.path(), 90);
    let cfg = write_config(work.path(), &cloud, &dump, "");
    // Recorded pace: 3 s of frames, stopped after about one.
    let text = std::fs::read_to_string(&cfg)
        .expect("read")
        .replace("pace = \"fast\"", "pace = \"recorded\"");
    std::fs::write(&cfg, text).expect("write");
    let sock_path = work.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).expect("bind notify socket");
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    // systemd sets WATCHDOG_PID to the service's pid: `exec` keeps the shell's.
    let child = Command::new("sh")
        .arg("-c")
        .arg("WATCHDOG_PID=$$ exec \"$0\" run --json --config \"$1\"")
        .arg(bin("semlink-edge"))
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "200000")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start edge");
    let pid = child.id();
    let mut seen = String::new();
    let mut stopped_at = None;
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline && !seen.contains("STOPPING=1") {
        if let Ok(n) = sock.recv(&mut buf) {
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
            seen.push('\n');
        }
        if stopped_at.is_none() && seen.contains("WATCHDOG=1") {
            // What systemctl stop does.
            let ok = Command::new("kill")
                .args(["-TERM", &pid.to_string()])
                .status()
                .expect("kill");
            assert!(ok.success());
            stopped_at = Some(Instant::now());
        }
    }
    let out = child.wait_with_output().expect("edge exits");
    let s = summary(&out);
    assert!(seen.contains("READY=1"), "{seen}");
    assert!(seen.contains("WATCHDOG=1"), "{seen}");
    assert!(seen.contains("STATUS=sent"), "{seen}");
    assert!(seen.contains("STOPPING=1"), "{seen}");
    // Stopped early, and every frame it read went out and was acknowledged.
    let read = s["frames_read"].as_u64().expect("frames_read");
    assert!(stopped_at.is_some() && read < 90, "read {read} of 90");
    assert_eq!(s["frames_acked"].as_u64(), Some(read));
    assert_eq!(s["frames_dropped"], 0);
}
