//! Bad input gives a clear error and the cloud stays up for the next client:
//! wrong token, garbage and truncated protobuf, mismatched dimensions, frames
//! without a header or with sequence 0, a depth payload crafted to overflow,
//! a dump with a missing PNG.

#![allow(clippy::unwrap_used)]

mod common;

use common::grpc::{acks_for, authed, connect, frame, hello, raw_stream, up};
use common::{stream, token_file, Cloud};
use prost::Message;
use semlink_proto::pb::{self, downlink_message, uplink_client::UplinkClient, uplink_message};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_clients_get_clear_errors_and_the_cloud_keeps_serving() {
    let work = tempfile::tempdir().unwrap();
    let mut cloud = Cloud::start(work.path());
    let url = cloud.url();

    // 1. Wrong token: the edge stops at once with a clear message.
    let wrong = work.path().join("wrong-token");
    std::fs::write(&wrong, "not-the-token\n").unwrap();
    let out = stream(&cloud, &common::fixture(), &wrong, 1);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("refused") && stderr.contains("bearer token"),
        "{stderr}"
    );
    cloud.assert_alive();

    // 2. Garbage instead of a protobuf hello.
    let (_, status) = raw_stream(&url, vec![vec![0xFF; 16]]).await;
    let status = status.expect("an error status");
    assert!(
        status.message().to_lowercase().contains("decode"),
        "{status:?}"
    );
    cloud.assert_alive();

    // 3. A valid hello, then a truncated frame: the session ends with a malformed-stream status.
    let hello_bytes = up(uplink_message::Msg::Hello(hello(8, 6))).encode_to_vec();
    let frame_bytes = up(uplink_message::Msg::Frame(frame(8, 6, 1))).encode_to_vec();
    let (got, status) = raw_stream(
        &url,
        vec![
            hello_bytes.clone(),
            frame_bytes[..frame_bytes.len() / 2].to_vec(),
        ],
    )
    .await;
    assert!(
        matches!(
            got.first().and_then(|m| m.msg.as_ref()),
            Some(downlink_message::Msg::Accepted(_))
        ),
        "{got:?}"
    );
    let status = status.expect("an error status");
    assert!(status.message().contains("malformed"), "{status:?}");
    cloud.assert_alive();

    // 4. Mismatched dimensions: the frame is rejected with a reason, the session goes on.
    let msgs = vec![
        up(uplink_message::Msg::Hello(pb::SessionHello {
            run_id: 43,
            ..hello(8, 6)
        })),
        up(uplink_message::Msg::Frame(frame(4, 3, 1))),
        up(uplink_message::Msg::Frame(frame(8, 6, 2))),
    ];
    let acks = acks_for(&url, msgs).await;
    assert_eq!(acks.len(), 2, "{acks:?}");
    assert_eq!(acks[0].status, pb::AckStatus::Rejected as i32);
    assert!(
        acks[0].detail.contains("4x3") && acks[0].detail.contains("8x6"),
        "{}",
        acks[0].detail
    );
    assert_eq!(acks[1].status, pb::AckStatus::Ok as i32, "{:?}", acks[1]);
    cloud.assert_alive();

    // 4b. No header, sequence 0, and a palette-rc depth payload whose palette
    // deltas overflow u32 (once spun a core forever): each rejected with its
    // reason, promptly.
    let mut overflowing = frame(8, 6, 2);
    let mut depth = vec![1u8, 2, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F, 0x02];
    depth.extend([0u8; 32]);
    overflowing.depth = Some(pb::DepthPayload {
        codec: pb::DepthCodec::PaletteRc as i32,
        width: 8,
        height: 6,
        data: depth,
    });
    let msgs = vec![
        up(uplink_message::Msg::Hello(pb::SessionHello {
            run_id: 44,
            depth_codec: pb::DepthCodec::PaletteRc as i32,
            ..hello(8, 6)
        })),
        up(uplink_message::Msg::Frame(pb::Frame {
            header: None,
            ..frame(8, 6, 1)
        })),
        up(uplink_message::Msg::Frame(frame(8, 6, 0))),
        up(uplink_message::Msg::Frame(overflowing)),
    ];
    let started = std::time::Instant::now();
    let acks = acks_for(&url, msgs).await;
    assert!(started.elapsed() < std::time::Duration::from_secs(10));
    assert_eq!(acks.len(), 3, "{acks:?}");
    for (ack, why) in acks.iter().zip(["no header", "sequence 0", "palette"]) {
        assert_eq!(ack.status, pb::AckStatus::Rejected as i32, "{ack:?}");
        assert!(ack.detail.contains(why), "{why}: {ack:?}");
    }
    cloud.assert_alive();

    // 5. An unknown model is refused before any frame.
    let channel = connect(&url).await;
    let learned = pb::SessionHello {
        color_codec: pb::ColorCodec::LearnedVq as i32,
        model_id: "vq-k512".into(),
        model_sha256: vec![0xAB; 32],
        ..hello(8, 6)
    };
    let err = UplinkClient::new(channel)
        .stream(authed(tokio_stream::iter(vec![up(
            uplink_message::Msg::Hello(learned),
        )])))
        .await
        .expect_err("refused");
    assert_eq!(err.code(), tonic::Code::FailedPrecondition);
    assert!(
        err.message().contains("vq-k512") && err.message().contains("abab"),
        "{err:?}"
    );
    cloud.assert_alive();

    // 6. A dump with a missing PNG: the edge names the file and sends nothing.
    let broken = work.path().join("broken-dump");
    copy_dir(&common::fixture(), &broken);
    let victim = std::fs::read_dir(broken.join("rgb"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    std::fs::remove_file(&victim).unwrap();
    let out = stream(&cloud, &broken, &token_file(work.path()), 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(victim.file_name().unwrap().to_str().unwrap())
            && stderr.contains("missing"),
        "{stderr}"
    );

    // After all that, a good client still streams everything.
    let out = stream(&cloud, &common::fixture(), &token_file(work.path()), 3);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["frames_acked"], 5);
    let metrics = cloud.http_get("/metrics").unwrap();
    assert!(
        metrics.contains("semlink_sessions_total{outcome=\"refused\"}"),
        "{metrics}"
    );
    assert!(
        metrics.contains("semlink_frames_total{outcome=\"rejected\"} 4"),
        "{metrics}"
    );
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}
