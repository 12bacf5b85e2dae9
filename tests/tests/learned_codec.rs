//! The learned colour codec end to end, with the shipped model (`models/codec/<id>/`, or
//! the model directories under `$SEMLINK_CODEC_MODELS`): the edge fetches the encoder
//! from `semlink-cloud serve --models`, streams codeword grids, and the cloud decodes
//! them (PSNR against the original, depth bit-exact); hellos and frames that name
//! another model or hash are refused; `semlink-cloud track --codec learned` tracks the
//! fixture through both halves. Without a model every test prints `SKIPPED`.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::grpc::up;
use common::{bin, edge, fixture, token_file, Cloud, TOKEN};
use semlink_proto::codewords::{bits_for, CodewordGrid};
use semlink_proto::manifest::{hex_to_bytes, ModelManifest};
use semlink_proto::pb::{self, downlink_message, uplink_client::UplinkClient, uplink_message};
use semlink_rgbd::quality::psnr_db;
use semlink_rgbd::tum::TumDump;

/// A servable VQ model: its directory (named by its id) and manifest.
struct Model {
    root: PathBuf,
    dir: PathBuf,
    manifest: ModelManifest,
}

impl Model {
    fn config(&self, key: &str) -> i64 {
        self.manifest.details["config"][key].as_i64().unwrap()
    }

    fn sha256(&self) -> Vec<u8> {
        hex_to_bytes(&self.manifest.encoder_sha256).unwrap()
    }
}

/// The first model directory (by name) that a VQ codec's cloud half can serve.
fn shipped_model() -> Option<Model> {
    shipped_models().into_iter().next()
}

/// Every model directory (by name) that a VQ codec's cloud half can serve.
fn shipped_models() -> Vec<Model> {
    let root = std::env::var_os("SEMLINK_CODEC_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|| common::repo_root().join("models/codec"));
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root)
        .map(|rd| rd.filter_map(Result::ok).map(|e| e.path()).collect())
        .unwrap_or_default();
    dirs.sort();
    let found: Vec<Model> = dirs
        .into_iter()
        .filter_map(|dir| {
            let manifest = ModelManifest::load(&dir.join("manifest.json")).ok()?;
            let vq = manifest.details.get("config")?.get("kind")?.as_str()? != "deep-jscc";
            let named = dir.file_name()?.to_str()? == manifest.model_id;
            (vq && named && dir.join(&manifest.encoder_file).is_file()).then(|| Model {
                root: root.clone(),
                dir,
                manifest,
            })
        })
        .collect();
    if found.is_empty() {
        eprintln!(
            "SKIPPED: no shipped codec model (no VQ model directory under {})",
            root.display()
        );
    }
    found
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn learned_frames_stream_and_arrive_decoded() {
    let Some(model) = shipped_model() else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(work.path(), &["--models", path_str(&model.root)]);
    let source = TumDump::open(fixture()).unwrap();
    let token = token_file(work.path());
    let out = stream_learned(&cloud, work.path(), &token, "robot", &model, "fast");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "edge failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    assert_eq!(summary["frames_acked"], source.len() as u64, "{summary}");
    assert_eq!(summary["frames_rejected"], 0, "{summary}");

    let received = TumDump::open(cloud.out.join("robot/run-1")).expect("cloud dump re-reads");
    assert_eq!(received.len(), source.len(), "every frame arrived");
    assert_eq!(received.associated_stamps(), source.associated_stamps());
    let mut psnrs = Vec::new();
    for i in 0..source.len() {
        let (a, b) = (source.load(i).unwrap(), received.load(i).unwrap());
        assert!(a.depth == b.depth, "frame {i}: depth not bit-identical");
        let p = psnr_db(&a.rgb, &b.rgb).unwrap();
        println!(
            "frame {i} learned ({}) PSNR {p:.2} dB",
            model.manifest.model_id
        );
        psnrs.push(p);
    }
    let mean = psnrs.iter().sum::<f64>() / psnrs.len() as f64;
    let min = psnrs.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "learned codec {} through serve at 20 dB: PSNR mean {mean:.2} dB, min {min:.2} dB over {} frames, {} colour bytes and {} ms edge encode per frame",
        model.manifest.model_id,
        psnrs.len(),
        summary["color_bytes_per_frame"],
        summary["color_encode_ms_per_frame"]
    );
    assert!(min > 15.0, "PSNR {min:.2} dB");
    // The grids go entropy-coded against the frame before: fewer bytes than packed.
    let cells = (640 / model.config("downsample")) * (480 / model.config("downsample"));
    let bits = i64::from(bits_for(model.config("codebook_size") as usize));
    let packed = 6 + (cells * bits + 7) / 8;
    let sent = summary["color_bytes_per_frame"].as_f64().unwrap();
    assert!(
        sent < 0.8 * packed as f64,
        "{sent} bytes per frame, packed {packed}"
    );
    let sessions = cloud.http_get("/sessions").unwrap();
    assert!(sessions.contains("\"frames_ok\":5"), "{sessions}");
}

/// A temporal grid whose reference frame never arrived is refused with a
/// keyframe request; the next intra grid decodes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grid_without_its_reference_frame_asks_for_a_keyframe() {
    let Some(model) = shipped_model() else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(work.path(), &["--models", path_str(&model.root)]);
    let id = model.manifest.model_id.clone();
    let mut stream = semlink_rgbd::color::codeword_rc::GridStreamEncoder::new(0);
    let mut msgs = vec![up(uplink_message::Msg::Hello(hello(&id, model.sha256())))];
    for sequence in 1..=4u64 {
        let mut f = frame(&model, sequence, &id);
        if sequence == 4 {
            stream.request_keyframe();
        }
        let grid = CodewordGrid::unpack(&f.color.as_ref().unwrap().data).unwrap();
        f.color.as_mut().unwrap().data = stream.encode(grid);
        // Frame 2 is lost on the way.
        if sequence != 2 {
            msgs.push(up(uplink_message::Msg::Frame(f)));
        }
    }
    let acks = common::grpc::acks_for(&cloud.url(), msgs).await;
    let status: Vec<(u64, i32, bool)> = acks
        .iter()
        .map(|a| (a.sequence, a.status, a.keyframe_request))
        .collect();
    let (ok, rejected) = (pb::AckStatus::Ok as i32, pb::AckStatus::Rejected as i32);
    assert_eq!(
        status,
        [(1, ok, false), (3, rejected, true), (4, ok, false)],
        "{acks:?}"
    );
    assert!(
        acks[1].detail.contains("needs frame 2"),
        "{}",
        acks[1].detail
    );
}

/// A knowledge-base update: the cloud offers an old and a new model at once; a
/// robot that switched streams with the new one while another, not yet switched,
/// keeps streaming with the old one, and both are decoded.
#[test]
fn robots_on_an_old_and_a_new_model_are_decoded_side_by_side() {
    let models = shipped_models();
    let [old, new, ..] = &models[..] else {
        eprintln!("SKIPPED: fewer than two shipped VQ codec models");
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start_with(work.path(), &["--models", path_str(&old.root)]);
    let token = token_file(work.path());
    let stream = |robot: &str, model: &Model| {
        stream_learned(&cloud, work.path(), &token, robot, model, "recorded")
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| stream("not-switched", old));
        let b = s.spawn(|| stream("switched", new));
        (a.join().unwrap(), b.join().unwrap())
    });
    for (robot, out, model) in [("not-switched", a, old), ("switched", b, new)] {
        assert!(
            out.status.success(),
            "{robot}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(s["frames_acked"], 5, "{robot}: {s}");
        assert_eq!(s["frames_rejected"], 0, "{robot}: {s}");
        let got = TumDump::open(cloud.out.join(format!("{robot}/run-1"))).unwrap();
        let sent = TumDump::open(fixture()).unwrap();
        let p = psnr_db(&sent.load(0).unwrap().rgb, &got.load(0).unwrap().rgb).unwrap();
        println!("{robot} on {}: {p:.2} dB", model.manifest.model_id);
        assert!(p > 15.0, "{robot}: {p:.2} dB");
    }
}

/// `semlink-edge stream --codec learned` of the fixture as `robot`'s run 1, with the
/// model fetched from the cloud into a cache of the robot's own.
fn stream_learned(
    cloud: &Cloud,
    work: &Path,
    token: &Path,
    robot: &str,
    model: &Model,
    pace: &str,
) -> std::process::Output {
    let cache = work.join(format!("cache-{robot}"));
    edge(&[
        "stream",
        "--dump",
        path_str(&fixture()),
        "--cloud",
        &cloud.url(),
        "--token-file",
        path_str(token),
        "--codec",
        "learned",
        "--model",
        &model.manifest.model_id,
        "--model-cache",
        path_str(&cache),
        "--snr-db",
        "20",
        "--robot-id",
        robot,
        "--pace",
        pace,
        "--run-id",
        "1",
        "--json",
    ])
}

fn hello(model_id: &str, sha256: Vec<u8>) -> pb::SessionHello {
    pb::SessionHello {
        robot_id: "probe".into(),
        color_codec: pb::ColorCodec::LearnedVq as i32,
        depth_codec: pb::DepthCodec::Raw as i32,
        model_id: model_id.into(),
        model_sha256: sha256,
        width: 64,
        height: 48,
        run_id: 7,
        ..Default::default()
    }
}

/// A 64x48 frame whose colour is the grid of all-zero indices for `model`.
fn frame(model: &Model, sequence: u64, model_id: &str) -> pb::Frame {
    let steps = model.config("downsample").ilog2();
    let (mut gw, mut gh) = (64u16, 48u16);
    for _ in 0..steps {
        (gw, gh) = (gw.div_ceil(2), gh.div_ceil(2));
    }
    let bits = bits_for(model.config("codebook_size") as usize);
    let grid = CodewordGrid::new(gw, gh, bits, vec![0; usize::from(gw) * usize::from(gh)]);
    let mut f = common::grpc::frame(64, 48, sequence);
    if let Some(h) = f.header.as_mut() {
        h.color_codec = pb::ColorCodec::LearnedVq as i32;
        h.model_id = model_id.into();
        h.model_sha256 = model.sha256();
        h.snr_db = 20.0;
    }
    f.color = Some(pb::ColorPayload {
        codec: pb::ColorCodec::LearnedVq as i32,
        data: grid.unwrap().pack(),
    });
    f
}

async fn open(
    cloud: &Cloud,
    messages: Vec<pb::UplinkMessage>,
) -> Result<tonic::Streaming<pb::DownlinkMessage>, tonic::Status> {
    let channel = tonic::transport::Endpoint::from_shared(cloud.url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut req = tonic::Request::new(tokio_stream::iter(messages));
    req.metadata_mut()
        .insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
    UplinkClient::new(channel)
        .stream(req)
        .await
        .map(tonic::Response::into_inner)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mismatched_models_are_refused_and_bad_frames_rejected() {
    let Some(model) = shipped_model() else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let mut cloud = Cloud::start_with(work.path(), &["--models", path_str(&model.root)]);
    let id = model.manifest.model_id.clone();

    // A hello whose hash is not the manifest's: refused, naming the model and both hashes.
    let mut wrong = model.sha256();
    wrong[0] ^= 0xff;
    let err = open(
        &cloud,
        vec![up(uplink_message::Msg::Hello(hello(&id, wrong)))],
    )
    .await
    .expect_err("hash mismatch refused");
    assert_eq!(err.code(), tonic::Code::FailedPrecondition, "{err:?}");
    assert!(
        err.message().contains(&id) && err.message().contains(&model.manifest.encoder_sha256),
        "{err:?}"
    );
    // An id this cloud does not have.
    let err = open(
        &cloud,
        vec![up(uplink_message::Msg::Hello(hello(
            "vq-elsewhere",
            model.sha256(),
        )))],
    )
    .await
    .expect_err("unknown model refused");
    assert!(
        err.message().contains("vq-elsewhere") && err.message().contains("not known"),
        "{err:?}"
    );
    cloud.assert_alive();

    // The right model: a frame naming another model, a truncated payload and a frame
    // with a wrong grid are rejected with their reason; a good one is decoded.
    let mut truncated = frame(&model, 2, &id);
    if let Some(c) = truncated.color.as_mut() {
        c.data.pop();
    }
    let mut wrong_grid = frame(&model, 3, &id);
    if let Some(c) = wrong_grid.color.as_mut() {
        let bits = bits_for(model.config("codebook_size") as usize);
        c.data = CodewordGrid::new(1, 1, bits, vec![0]).unwrap().pack();
    }
    let messages = vec![
        up(uplink_message::Msg::Hello(hello(&id, model.sha256()))),
        up(uplink_message::Msg::Frame(frame(&model, 1, "vq-other"))),
        up(uplink_message::Msg::Frame(truncated)),
        up(uplink_message::Msg::Frame(wrong_grid)),
        up(uplink_message::Msg::Frame(frame(&model, 4, &id))),
    ];
    let mut inbound = open(&cloud, messages).await.expect("accepted");
    let mut acks = Vec::new();
    while let Some(m) = inbound.message().await.unwrap() {
        if let Some(downlink_message::Msg::Ack(a)) = m.msg {
            acks.push(a);
        }
    }
    assert_eq!(acks.len(), 4, "{acks:?}");
    let rejected = pb::AckStatus::Rejected as i32;
    assert_eq!(acks[0].status, rejected);
    assert!(
        acks[0].detail.contains("vq-other") && acks[0].detail.contains(&id),
        "{}",
        acks[0].detail
    );
    assert_eq!(acks[1].status, rejected);
    assert!(acks[1].detail.contains("truncated"), "{}", acks[1].detail);
    assert_eq!(acks[2].status, rejected);
    assert!(acks[2].detail.contains("1x1"), "{}", acks[2].detail);
    assert_eq!(acks[3].status, pb::AckStatus::Ok as i32, "{:?}", acks[3]);
    cloud.assert_alive();
}

#[test]
fn track_learned_writes_a_trajectory() {
    let Some(model) = shipped_model() else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let traj = work.path().join("traj.txt");
    let res = Command::new(bin("semlink-cloud"))
        .args(["track", "--json", "--codec", "learned", "--snr-db", "20"])
        .arg("--codec-model")
        .arg(&model.dir)
        .arg("--dump")
        .arg(fixture())
        .arg("--out")
        .arg(&traj)
        .output()
        .expect("run semlink-cloud track");
    assert!(
        res.status.success(),
        "track failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&res.stdout).expect("track JSON");
    println!("{report}");
    assert_eq!(report["codec"], "learned");
    assert_eq!(report["frames"], 5, "{report}");
    let poses = std::fs::read_to_string(&traj).unwrap();
    let poses = poses
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count();
    assert!(poses >= 2, "{poses} poses in the trajectory: {report}");
}

#[test]
fn track_learned_without_a_model_says_so() {
    let work = tempfile::tempdir().unwrap();
    let res = Command::new(bin("semlink-cloud"))
        .args(["track", "--codec", "learned", "--dump"])
        .arg(fixture())
        .arg("--out")
        .arg(work.path().join("traj.txt"))
        // No models/codec here.
        .current_dir(work.path())
        .output()
        .expect("run semlink-cloud track");
    assert!(!res.status.success());
    let stderr = String::from_utf8_lossy(&res.stderr);
    assert!(
        stderr.contains("models/codec") && stderr.contains("--codec-model"),
        "{stderr}"
    );
}
