//! Store-and-forward: a live source (`--pace recorded`) whose cloud is unreachable
//! for a while fills its small queue; without a spool the oldest frames are dropped,
//! with `--spool-dir` they wait on disk and every frame of the dump ends up in the
//! cloud's dump once the cloud is up, in order, counted as late.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use common::{bin, fixture, free_port, token_file, Cloud, TOKEN};
use semlink_rgbd::tum::TumDump;

/// An edge streaming the fixture live to a port where no cloud listens yet.
fn edge_waiting_for(port: u16, work: &Path, spool: Option<&Path>) -> Child {
    let token = token_file(work);
    let mut cmd = Command::new(bin("semlink-edge"));
    cmd.args(["stream", "--dump"])
        .arg(fixture())
        .args([
            "--cloud",
            &format!("http://127.0.0.1:{port}"),
            "--token-file",
        ])
        .arg(&token)
        .args([
            "--pace",
            "recorded",
            "--queue",
            "2",
            "--max-retries",
            "40",
            "--run-id",
            "1",
            "--json",
        ]);
    if let Some(dir) = spool {
        cmd.arg("--spool-dir").arg(dir);
    }
    cmd.stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn outage(spool: bool) -> (serde_json::Value, usize, serde_json::Value) {
    let work = tempfile::tempdir().unwrap();
    let port = free_port();
    let spool_dir = work.path().join("spool");
    let edge = edge_waiting_for(port, work.path(), spool.then_some(spool_dir.as_path()));
    // The fixture's 5 frames are read at 30 fps while the link is down.
    std::thread::sleep(Duration::from_millis(1200));
    let cloud = Cloud::start_on(work.path(), port, &[]);
    let out = edge.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stored = TumDump::open(cloud.out.join("robot/run-1")).map_or(0, |d| d.len());
    let status = cloud
        .http_get(&format!("/runs/robot/1?token={TOKEN}"))
        .map(|s| serde_json::from_str(&s).unwrap())
        .unwrap_or_default();
    (summary, stored, status)
}

#[test]
fn a_spooled_outage_loses_nothing() {
    let (summary, stored, _) = outage(false);
    println!("without a spool: {summary}");
    assert!(
        summary["frames_dropped"].as_u64() > Some(0),
        "the outage should overflow the queue"
    );
    assert!(stored < 5);

    let (summary, stored, status) = outage(true);
    println!("with a spool: {summary}");
    assert_eq!(summary["frames_dropped"], 0, "{summary}");
    assert!(summary["frames_spooled"].as_u64() > Some(0), "{summary}");
    assert_eq!(stored, 5, "every frame of the dump in the cloud's dump");
    assert_eq!(status["frames_late"], summary["frames_spooled"], "{status}");
}
