//! Hundreds of hostile sessions against one cloud: garbage and truncated protobuf,
//! overflowing varints, frames of the wrong size, size bombs, random bytes in every
//! colour and depth codec. Every stream is answered within seconds, the cloud keeps
//! serving, and afterwards it is idle (CPU near zero) with threads and memory bounded.

#![allow(clippy::unwrap_used)]

mod common;

use std::time::{Duration, Instant};

use common::grpc::{frame, hello, raw_stream, up};
use common::Cloud;
use prost::Message;
use rand::{Rng, SeedableRng};
use semlink_proto::pb::{self, uplink_message};

const SESSIONS: usize = 240;
const AT_ONCE: usize = 16;
/// Every session must be answered (acks or an error status) within this.
const ANSWER_WITHIN: Duration = Duration::from_secs(10);

fn hello_bytes(color: pb::ColorCodec, depth: pb::DepthCodec) -> Vec<u8> {
    let mut h = hello(64, 48);
    h.color_codec = color as i32;
    h.depth_codec = depth as i32;
    up(uplink_message::Msg::Hello(h)).encode_to_vec()
}

/// The messages of hostile session `i`.
fn session(i: usize, rng: &mut rand::rngs::StdRng) -> Vec<Vec<u8>> {
    let junk = |rng: &mut rand::rngs::StdRng, n: usize| -> Vec<u8> {
        (0..n).map(|_| rng.random::<u8>()).collect()
    };
    let raw_hello = hello_bytes(pb::ColorCodec::Raw, pb::DepthCodec::Raw);
    let with_frame = |f: pb::Frame| {
        vec![
            raw_hello.clone(),
            up(uplink_message::Msg::Frame(f)).encode_to_vec(),
        ]
    };
    match i % 8 {
        // Random bytes as the first message.
        0 => vec![junk(rng, 1 + i % 300)],
        // A varint that never ends within 64 bits.
        1 => vec![vec![
            0x0a, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
        ]],
        // A hello cut short.
        2 => {
            let mut h = raw_hello.clone();
            h.truncate(h.len() / 2);
            vec![h]
        }
        // Frames of another size than the session's.
        3 => with_frame(frame(640, 480, 1)),
        // A depth payload that claims to be huge.
        4 => {
            let mut f = frame(64, 48, 1);
            if let Some(d) = f.depth.as_mut() {
                d.width = 60_000;
                d.height = 60_000;
            }
            with_frame(f)
        }
        // Random bytes in a JPEG session, then in each depth codec.
        5 => {
            let mut f = frame(64, 48, 1);
            f.header.as_mut().unwrap().color_codec = pb::ColorCodec::Jpeg as i32;
            f.color = Some(pb::ColorPayload {
                codec: pb::ColorCodec::Jpeg as i32,
                data: junk(rng, 2000),
            });
            vec![
                hello_bytes(pb::ColorCodec::Jpeg, pb::DepthCodec::Raw),
                up(uplink_message::Msg::Frame(f)).encode_to_vec(),
            ]
        }
        6 => {
            let codec = [
                pb::DepthCodec::Png,
                pb::DepthCodec::RvlZstd,
                pb::DepthCodec::PaletteRc,
            ][i % 3];
            let mut f = frame(64, 48, 1);
            f.depth = Some(pb::DepthPayload {
                codec: codec as i32,
                width: 64,
                height: 48,
                data: junk(rng, 1 + i % 5000),
            });
            vec![
                hello_bytes(pb::ColorCodec::Raw, codec),
                up(uplink_message::Msg::Frame(f)).encode_to_vec(),
            ]
        }
        // A good hello, then garbage in the stream.
        _ => vec![raw_hello, junk(rng, 64)],
    }
}

fn proc_field(pid: u32, key: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

/// User + system CPU time of the process, in clock ticks.
fn cpu_ticks(pid: u32) -> u64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command name (which may hold spaces) start after ')'.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hundreds_of_hostile_sessions_are_answered_and_leave_the_cloud_idle() {
    let work = tempfile::tempdir().unwrap();
    let mut cloud = Cloud::start_with(
        work.path(),
        &["--localize", "--max-runs", "4", "--run-idle-s", "1"],
    );
    let url = cloud.url();
    let threads_at_start = proc_field(cloud.pid(), "Threads:");
    let mut rng = rand::rngs::StdRng::seed_from_u64(15);
    let sessions: Vec<Vec<Vec<u8>>> = (0..SESSIONS).map(|i| session(i, &mut rng)).collect();
    let started = Instant::now();
    let mut slowest = Duration::ZERO;
    for batch in sessions.chunks(AT_ONCE) {
        let tasks: Vec<_> = batch
            .iter()
            .cloned()
            .map(|msgs| {
                let url = url.clone();
                tokio::spawn(async move {
                    let t = Instant::now();
                    let answered =
                        tokio::time::timeout(ANSWER_WITHIN, raw_stream(&url, msgs)).await;
                    (answered.is_ok(), t.elapsed())
                })
            })
            .collect();
        for t in tasks {
            let (answered, took) = t.await.unwrap();
            assert!(
                answered,
                "a hostile session was not answered within {ANSWER_WITHIN:?}"
            );
            slowest = slowest.max(took);
        }
    }
    println!(
        "{SESSIONS} hostile sessions in {:.1} s, slowest answer {:.0} ms",
        started.elapsed().as_secs_f64(),
        slowest.as_secs_f64() * 1e3
    );
    cloud.assert_alive();

    // Idle afterwards: runs end after --run-idle-s, then no thread spins.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let pid = cloud.pid();
    let (t0, c0) = (Instant::now(), cpu_ticks(pid));
    tokio::time::sleep(Duration::from_secs(2)).await;
    let ticks_per_s = 100.0; // USER_HZ on Linux
    let cpu = (cpu_ticks(pid) - c0) as f64 / ticks_per_s / t0.elapsed().as_secs_f64();
    let threads = proc_field(pid, "Threads:");
    let rss_kb = proc_field(pid, "VmRSS:");
    println!(
        "idle: {:.1} % of a core, {threads} threads ({threads_at_start} at start), RSS {} MB",
        cpu * 100.0,
        rss_kb / 1024
    );
    assert!(
        cpu < 0.05,
        "the cloud is busy after the clients left: {:.1} %",
        cpu * 100.0
    );
    // Runs' stages are tasks on pools started with the service: no thread stays
    // behind, none was added per run (a little room for the server's own
    // short-lived blocking threads).
    assert!(
        threads <= threads_at_start + 2,
        "{threads} threads, {threads_at_start} at start"
    );
    assert!(rss_kb < 1 << 20, "RSS {rss_kb} kB");
    // And it still takes a good stream.
    let token = common::token_file(work.path());
    let out = common::stream(&cloud, &common::fixture(), &token, 1);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
