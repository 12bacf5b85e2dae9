//! Acknowledged means on disk: a run that ends (idle longer than `--run-idle-s`)
//! or a cloud killed with SIGKILL and restarted on the same `--out` resumes the run
//! from disk. The dump is appended to, never truncated; the last stored sequence
//! comes from disk, so the edge skips what is held; every acknowledged frame ends up
//! in the dump and in the trajectory.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{acked, fixture, stream, token_file, Cloud, TOKEN};
use semlink_rgbd::tum::TumDump;

/// The fixture's first `n` frames, as a dump of its own.
fn first_frames(dir: &Path, n: usize) -> std::path::PathBuf {
    let out = dir.join(format!("first-{n}"));
    let src = fixture();
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), out.join(sub).join(e.file_name())).unwrap();
        }
    }
    for list in ["rgb.txt", "depth.txt"] {
        let text = std::fs::read_to_string(src.join(list)).unwrap();
        let (comments, entries): (Vec<&str>, Vec<&str>) =
            text.lines().partition(|l| l.starts_with('#'));
        let kept: Vec<&str> = comments
            .into_iter()
            .chain(entries.into_iter().take(n))
            .collect();
        std::fs::write(out.join(list), kept.join("\n") + "\n").unwrap();
    }
    for f in std::fs::read_dir(&src).unwrap() {
        let f = f.unwrap();
        let name = f.file_name();
        if f.path().is_file() && name != "rgb.txt" && name != "depth.txt" {
            std::fs::copy(f.path(), out.join(name)).unwrap();
        }
    }
    out
}

fn poses(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("trajectory.txt"))
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count()
}

fn wait(what: &str, done: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !done() {
        assert!(Instant::now() < deadline, "waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn finished(cloud: &Cloud) -> bool {
    cloud
        .http_get(&format!("/runs/robot/1?token={TOKEN}"))
        .is_some_and(|s| s.contains("\"state\":\"finished\""))
}

#[test]
fn a_run_resumed_after_its_idle_end_keeps_every_frame() {
    let work = tempfile::tempdir().unwrap();
    let token = token_file(work.path());
    let cloud = Cloud::start_with(work.path(), &["--localize", "--run-idle-s", "1"]);
    let run_dir = cloud.out.join("robot/run-1");
    assert_eq!(
        acked(&stream(&cloud, &first_frames(work.path(), 3), &token, 1)),
        3
    );
    wait("the run to end", || finished(&cloud));
    wait("its trajectory", || poses(&run_dir) == 3);

    // The outage is over: the edge streams the whole dump again, same run.
    let out = stream(&cloud, &fixture(), &token, 1);
    assert_eq!(acked(&out), 5, "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // The three held frames are not sent again (the edge counts them as duplicates).
    assert_eq!(summary["frames_sent"], 2, "{summary}");
    assert_eq!(summary["frames_duplicate"], 3, "{summary}");
    assert_eq!(
        TumDump::open(&run_dir).unwrap().len(),
        5,
        "appended, not truncated"
    );
    wait("the resumed run to end and its trajectory", || {
        poses(&run_dir) == 5
    });
}

#[test]
fn a_cloud_killed_mid_run_resumes_the_run_from_disk() {
    let work = tempfile::tempdir().unwrap();
    let token = token_file(work.path());
    let mut cloud = Cloud::start_with(work.path(), &["--localize"]);
    let run_dir = cloud.out.join("robot/run-1");
    assert_eq!(
        acked(&stream(&cloud, &first_frames(work.path(), 3), &token, 1)),
        3
    );
    cloud.kill();
    let cloud = Cloud::start_with(work.path(), &["--localize", "--run-idle-s", "1"]);
    let out = stream(&cloud, &fixture(), &token, 1);
    assert_eq!(acked(&out), 5, "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(
        TumDump::open(&run_dir).unwrap().len(),
        5,
        "appended, not truncated"
    );
    let sequences = std::fs::read_to_string(run_dir.join("sequences.txt")).unwrap();
    assert_eq!(
        sequences.lines().collect::<Vec<_>>(),
        ["1", "2", "3", "4", "5"]
    );
    wait("every stored frame in the trajectory", || {
        finished(&cloud) && poses(&run_dir) == 5
    });
}
