//! Per-robot tokens (`serve --robot-tokens`): a robot's token opens only its own
//! sessions, another robot's id with it is PERMISSION_DENIED, the shared token
//! still opens every robot, and the file is re-read on SIGHUP.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::process::Output;

use common::{acked, fixture, stream_with, token_file, Cloud};
use semlink_proto::manifest::sha256_hex;

fn stream_as(cloud: &Cloud, robot: &str, token: &Path, run_id: u64) -> Output {
    let extra = ["--robot-id", robot, "--max-retries", "0"];
    stream_with(cloud, &fixture(), token, run_id, &extra)
}

#[test]
fn a_robot_token_opens_only_its_robot_and_the_file_reloads_on_sighup() {
    let work = tempfile::tempdir().unwrap();
    let token = |name: &str, value: &str| {
        let p = work.path().join(name);
        std::fs::write(&p, format!("{value}\n")).unwrap();
        p
    };
    let (tok1, tok2) = (
        token("tok-1", "robot-one-secret"),
        token("tok-2", "robot-two-secret"),
    );
    let line = |robot: &str, value: &str| format!("{robot} {}\n", sha256_hex(value.as_bytes()));
    let robots = work.path().join("robot-tokens");
    std::fs::write(
        &robots,
        format!("# robot sha256\n{}", line("r1", "robot-one-secret")),
    )
    .unwrap();
    let mut cloud = Cloud::start_with(work.path(), &["--robot-tokens", robots.to_str().unwrap()]);

    assert_eq!(acked(&stream_as(&cloud, "r1", &tok1, 1)), 5);

    let out = stream_as(&cloud, "r2", &tok1, 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("PermissionDenied") && stderr.contains("`r1`"),
        "{stderr}"
    );
    assert!(!cloud.out.join("r2").exists(), "no run opened for r2");

    let out = stream_as(&cloud, "r2", &tok2, 3);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("bearer token"), "{stderr}");

    // r2 gets its token; SIGHUP makes the cloud re-read the file.
    std::fs::write(
        &robots,
        line("r1", "robot-one-secret") + &line("r2", "robot-two-secret"),
    )
    .unwrap();
    let hup = std::process::Command::new("kill")
        .args(["-HUP", &cloud.pid().to_string()])
        .status()
        .unwrap();
    assert!(hup.success());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut run = 4;
    loop {
        let out = stream_as(&cloud, "r2", &tok2, run);
        if out.status.success() {
            assert_eq!(acked(&out), 5);
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "r2's token not taken after SIGHUP: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
        run += 1;
    }

    // The shared token still opens any robot.
    assert_eq!(
        acked(&stream_as(&cloud, "r3", &token_file(work.path()), 1)),
        5
    );
    cloud.assert_alive();
}
