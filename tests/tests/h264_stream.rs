//! H.264 colour end to end: `semlink-edge stream --codec h264` → `serve --map`,
//! every frame decoded, tracked and fused; and a frame whose reference was lost
//! is refused with a keyframe request until a keyframe comes.

#![allow(clippy::unwrap_used)]

mod common;

use std::time::{Duration, Instant};

use common::grpc::{acks_for, frame, hello, up};
use common::{edge, fixture, repo_root, token_file, Cloud, TOKEN};
use semlink_proto::pb::{self, uplink_message};
use semlink_rgbd::color::{ColorCodec, H264Codec, H264Settings};
use semlink_rgbd::quality::psnr_db;
use semlink_rgbd::tum::TumDump;

fn status(cloud: &Cloud, run: u64) -> serde_json::Value {
    let body = cloud
        .http_get(&format!("/runs/robot/{run}?token={TOKEN}"))
        .expect("run status");
    serde_json::from_str(&body).unwrap()
}

#[test]
fn h264_frames_are_decoded_tracked_and_mapped_live() {
    let work = tempfile::tempdir().unwrap();
    let seg = repo_root().join("models/seg");
    let cloud = Cloud::start_with(
        work.path(),
        &[
            "--map",
            "--seg-model",
            seg.to_str().unwrap(),
            "--map-policy",
            "every-frame",
        ],
    );
    let token = token_file(work.path());
    let out = edge(&[
        "stream",
        "--dump",
        fixture().to_str().unwrap(),
        "--cloud",
        &cloud.url(),
        "--token-file",
        token.to_str().unwrap(),
        "--codec",
        "h264",
        "--h264-qp",
        "26",
        "--pace",
        "fast",
        "--run-id",
        "3",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["frames_acked"], 5, "{summary}");
    assert_eq!(summary["frames_rejected"], 0, "{summary}");

    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let s = status(&cloud, 3);
        if s["frames_fused"] == 5 {
            assert_eq!(s["frames_tracked"], 5, "{s}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "waiting for every frame fused: {s}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let ply = cloud
        .http_get_bytes(&format!("/runs/robot/3/map.ply?token={TOKEN}"))
        .unwrap();
    assert!(ply.len() > 1000, "a map with voxels: {} bytes", ply.len());

    // What the cloud decoded is the stream, frame for frame.
    let sent = TumDump::open(fixture()).unwrap();
    let got = TumDump::open(cloud.out.join("robot/run-3")).unwrap();
    assert_eq!(got.len(), sent.len());
    for i in 0..sent.len() {
        let (a, b) = (sent.load(i).unwrap(), got.load(i).unwrap());
        assert!(a.depth == b.depth, "frame {i}: depth not bit-identical");
        let p = psnr_db(&a.rgb, &b.rgb).unwrap();
        println!("frame {i}: H.264 qp26 PSNR {p:.2} dB");
        assert!(p > 30.0, "frame {i}: {p:.2} dB");
    }
    println!(
        "H.264 qp26 through serve: {} colour bytes per frame",
        summary["color_bytes_per_frame"]
    );
}

/// 64x48 frames panning across a smooth pattern, coded as one H.264 stream.
fn h264_frames(n: usize) -> Vec<pb::Frame> {
    let mut codec = H264Codec::new(H264Settings {
        qp: 26,
        keyframe_interval: 0,
    })
    .unwrap();
    (0..n)
        .map(|i| {
            let img = image::RgbImage::from_fn(64, 48, |x, y| {
                let u = (x + i as u32) as f32;
                let a = (u * 0.2).sin() * (y as f32 * 0.15).cos();
                image::Rgb([(128.0 + 90.0 * a) as u8, (60.0 + 2.0 * y as f32) as u8, 90])
            });
            if i == n - 1 {
                codec.request_keyframe();
            }
            let mut f = frame(64, 48, i as u64 + 1);
            f.header.as_mut().unwrap().color_codec = pb::ColorCodec::H264 as i32;
            f.color = Some(codec.encode(&img).unwrap());
            f
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lost_reference_is_refused_with_a_keyframe_request() {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start(work.path());
    let mut h = hello(64, 48);
    h.color_codec = pb::ColorCodec::H264 as i32;
    let frames = h264_frames(6);
    // Frame 2 never arrives: 3 and 4 have no reference, 6 is a keyframe.
    let mut msgs = vec![up(uplink_message::Msg::Hello(h.clone()))];
    for i in [0, 2, 3, 5] {
        msgs.push(up(uplink_message::Msg::Frame(frames[i].clone())));
    }
    let acks = acks_for(&cloud.url(), msgs).await;
    let by_seq = |s: u64| acks.iter().find(|a| a.sequence == s).unwrap();
    assert_eq!(acks.len(), 4, "{acks:?}");
    let ok = pb::AckStatus::Ok as i32;
    assert!(by_seq(1).status == ok && !by_seq(1).keyframe_request);
    // Undecodable for good: REJECTED (a resend cannot help), with the reason.
    let lost = by_seq(3);
    assert_eq!(lost.status, pb::AckStatus::Rejected as i32, "{lost:?}");
    assert!(lost.keyframe_request, "{lost:?}");
    assert!(lost.detail.contains("needs frame 2"), "{}", lost.detail);
    // Asked once per broken chain, not on every frame after it.
    assert_eq!(by_seq(4).status, pb::AckStatus::Rejected as i32);
    assert!(!by_seq(4).keyframe_request, "{:?}", by_seq(4));
    assert!(
        by_seq(6).status == ok && !by_seq(6).keyframe_request,
        "{:?}",
        by_seq(6)
    );
    let held = TumDump::open(cloud.out.join("probe/run-42")).unwrap();
    assert_eq!(held.len(), 2, "frames 1 and 6");

    // An odd frame size cannot be H.264: refused at the hello, with the reason.
    h.width = 63;
    h.run_id = 43;
    let (got, end) = common::grpc::raw_stream(
        &cloud.url(),
        vec![prost::Message::encode_to_vec(&up(
            uplink_message::Msg::Hello(h),
        ))],
    )
    .await;
    assert!(got.is_empty(), "{got:?}");
    let end = end.expect("refused");
    assert!(end.message().contains("even sizes"), "{end:?}");
}
