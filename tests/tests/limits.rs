//! Bounded resources: beyond `--max-sessions`, `--max-runs` or `--max-runs-per-robot`
//! a client is refused with RESOURCE_EXHAUSTED naming the limit, the others keep
//! streaming, and a frame bigger than its session's raw frame size is REJECTED.

#![allow(clippy::unwrap_used)]

mod common;

use std::process::Output;
use std::time::{Duration, Instant};

use common::{acked, fixture, stream_with, token_file, Cloud, TOKEN};
use semlink_proto::pb::{self, uplink_client::UplinkClient, uplink_message};
use tokio_stream::StreamExt;

fn stream_as(cloud: &Cloud, robot: &str, run: u64) -> Output {
    let work = cloud.out.parent().unwrap();
    let token = token_file(work);
    let extra = ["--robot-id", robot, "--max-retries", "0"];
    stream_with(cloud, &fixture(), &token, run, &extra)
}

/// The fixture streamed by an edge process, waited for off the async threads.
async fn stream_off_thread(cloud: &Cloud) -> Output {
    let (url, work) = (cloud.url(), cloud.out.parent().unwrap().to_path_buf());
    tokio::task::spawn_blocking(move || {
        let (token, dump) = (token_file(&work), fixture());
        let args = [
            "stream",
            "--dump",
            dump.to_str().unwrap(),
            "--cloud",
            &url,
            "--token-file",
            token.to_str().unwrap(),
            "--max-retries",
            "0",
            "--json",
        ];
        common::edge(&args)
    })
    .await
    .unwrap()
}

fn refused_by(out: &Output, flag: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "not refused");
    assert!(
        stderr.contains("ResourceExhausted") && stderr.contains(flag),
        "{stderr}"
    );
}

#[test]
fn runs_beyond_the_limits_are_refused_with_the_limit_named() {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(
        work.path(),
        &[
            "--max-runs",
            "2",
            "--max-runs-per-robot",
            "1",
            "--run-idle-s",
            "600",
        ],
    );
    assert_eq!(acked(&stream_as(&cloud, "a", 1)), 5);
    // Run 1 of robot a stays open (idle, not yet finished): a's second run is refused…
    refused_by(&stream_as(&cloud, "a", 2), "--max-runs-per-robot");
    // …its first run takes a reconnect as ever, and another robot still gets a run.
    assert_eq!(acked(&stream_as(&cloud, "a", 1)), 5);
    assert_eq!(acked(&stream_as(&cloud, "b", 1)), 5);
    refused_by(&stream_as(&cloud, "c", 1), "--max-runs");
    assert!(!cloud.out.join("c").exists() && !cloud.out.join("a/run-2").exists());
}

fn hello(robot: &str, width: u32, height: u32) -> pb::UplinkMessage {
    pb::UplinkMessage {
        msg: Some(uplink_message::Msg::Hello(pb::SessionHello {
            robot_id: robot.into(),
            color_codec: pb::ColorCodec::Raw as i32,
            depth_codec: pb::DepthCodec::Raw as i32,
            width,
            height,
            run_id: 7,
            auth_token: TOKEN.into(),
            ..Default::default()
        })),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_beyond_the_limit_are_refused_and_oversized_frames_rejected() {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(work.path(), &["--max-sessions", "1"]);
    let channel = tonic::transport::Endpoint::from_shared(cloud.url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    // One session held open (a 4x4 raw stream).
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(hello("holder", 4, 4)).await.unwrap();
    let mut downlink = UplinkClient::new(channel)
        .stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    let accepted = downlink.next().await.unwrap().unwrap();
    assert!(matches!(
        accepted.msg,
        Some(pb::downlink_message::Msg::Accepted(_))
    ));

    let edge = stream_off_thread(&cloud).await;
    refused_by(&edge, "--max-sessions");

    // A frame far bigger than a 4x4 session's raw size is rejected, not decoded.
    let frame = pb::Frame {
        header: Some(pb::FrameHeader {
            sequence: 1,
            ..Default::default()
        }),
        color: Some(pb::ColorPayload {
            data: vec![0; 200 << 10],
            ..Default::default()
        }),
        ..Default::default()
    };
    tx.send(pb::UplinkMessage {
        msg: Some(uplink_message::Msg::Frame(frame)),
    })
    .await
    .unwrap();
    let ack = match downlink.next().await.unwrap().unwrap().msg {
        Some(pb::downlink_message::Msg::Ack(a)) => a,
        other => panic!("expected an ack, got {other:?}"),
    };
    assert_eq!(ack.status, pb::AckStatus::Rejected as i32, "{ack:?}");
    assert!(ack.detail.contains("at most"), "{ack:?}");

    // The held session ends: the next edge streams.
    drop(tx);
    while downlink.next().await.is_some() {}
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let out = stream_off_thread(&cloud).await;
        if out.status.success() {
            assert_eq!(acked(&out), 5);
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The process's threads by name.
fn threads_of(pid: u32) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .map(|n| n.trim().to_string())
        .collect();
    names.sort();
    names
}

/// A run's stages are tasks on the pools every run shares (`--stage-threads`): runs
/// held open add no threads (before, each added four with `--localize`).
#[test]
fn open_runs_share_the_stage_threads() {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(
        work.path(),
        &[
            "--localize",
            "--stage-threads",
            "2",
            "--run-idle-s",
            "600",
            "--max-runs",
            "16",
        ],
    );
    let open_run = |robot: &str| {
        let out = stream_as(&cloud, robot, 1);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(acked(&out), 5);
    };
    open_run("robot-0");
    let with_one = threads_of(cloud.pid());
    for r in 1..8 {
        open_run(&format!("robot-{r}"));
    }
    let with_eight = threads_of(cloud.pid());
    let runs = cloud.http_get(&format!("/runs?token={TOKEN}")).unwrap();
    assert_eq!(runs.matches("\"live\"").count(), 8, "{runs}");
    println!("threads with one run open: {with_one:?}; with eight: {with_eight:?}");
    // A little room for the server's own short-lived blocking threads.
    assert!(
        with_eight.len() <= with_one.len() + 3,
        "threads with one run: {with_one:?}; with eight: {with_eight:?}"
    );
}
