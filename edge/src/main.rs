//! `semlink-edge`: stream a recorded or live RGB-D source to the semlink cloud.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use semlink_edge::capture::{self, DumpSource, Pace, RgbdSource};
use semlink_edge::encode::{make_color_codec, ColorChoice, FrameEncoder};
use semlink_edge::pipeline::{self, StreamConfig};
use semlink_edge::uplink::UplinkConfig;
use semlink_proto::pb;
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::tum::TumDump;

#[derive(Parser)]
#[command(name = "semlink-edge", version, about = "semlink edge agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Stream a TUM-layout dump to the cloud.
    Stream(StreamArgs),
    /// Bytes and time per frame of every colour and depth codec on a dump.
    Bench {
        #[arg(long)]
        dump: PathBuf,
        /// Use only the first N associated frames.
        #[arg(long)]
        frames: Option<usize>,
        /// Print one JSON object instead of tables.
        #[arg(long)]
        json: bool,
    },
    /// Record a source to a TUM-layout dump (lossless PNGs).
    Record {
        #[arg(long)]
        dump: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::Args)]
struct StreamArgs {
    #[arg(long)]
    dump: PathBuf,
    /// Cloud gRPC endpoint, e.g. http://127.0.0.1:50051
    #[arg(long)]
    cloud: String,
    /// File holding the bearer token (never pass the token itself on the command line).
    #[arg(long)]
    token_file: PathBuf,
    #[arg(long, value_enum, default_value = "jpeg")]
    codec: ColorChoice,
    #[arg(long, default_value_t = 90)]
    jpeg_quality: u8,
    /// raw, png, rvl-zstd or palette-rc
    #[arg(long, default_value = "palette-rc")]
    depth_codec: DepthCodecKind,
    #[arg(long, value_enum, default_value = "recorded")]
    pace: Pace,
    #[arg(long, default_value = "robot")]
    robot_id: String,
    /// Identifies this run to the cloud (default: the start time in ms).
    #[arg(long)]
    run_id: Option<u64>,
    /// Colour–depth association bound in ms (TUM associate.py default: 20).
    #[arg(long, default_value_t = 20.0)]
    max_diff_ms: f64,
    #[arg(long, default_value_t = 32)]
    queue: usize,
    #[arg(long, default_value_t = 8)]
    window: usize,
    #[arg(long, default_value_t = 10)]
    max_retries: u32,
    /// Channel SNR to encode for, in dB (used by the learned codec).
    #[arg(long, default_value_t = 20.0)]
    snr_db: f32,
    #[arg(long)]
    json: bool,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Stream(args) => stream(args),
        Command::Bench { dump, frames, json } => {
            let dump =
                TumDump::open(&dump).with_context(|| format!("opening dump {}", dump.display()))?;
            let report = semlink_edge::bench::run(&dump, frames, !json)?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
        Command::Record { dump, out } => {
            let mut source =
                DumpSource::open(&dump, semlink_rgbd::tum::DEFAULT_MAX_DIFF_NS, Pace::Fast)?;
            let n = capture::record(&mut source, &out)
                .with_context(|| format!("recording to {}", out.display()))?;
            eprintln!("recorded {n} frames to {}", out.display());
            Ok(())
        }
    }
}

fn stream(args: StreamArgs) -> Result<()> {
    let token = read_token(&args.token_file)?;
    if !(0.0..=1000.0).contains(&args.max_diff_ms) {
        bail!("--max-diff-ms must be within 0..1000");
    }
    let source = DumpSource::open(&args.dump, (args.max_diff_ms * 1e6) as u64, args.pace)
        .with_context(|| format!("opening dump {}", args.dump.display()))?;
    if source.dump().is_empty() {
        bail!("{}: no associated colour/depth pairs", args.dump.display());
    }
    let intrinsics = source
        .intrinsics()
        .ok_or_else(|| semlink_edge::EdgeError::NoIntrinsics(args.dump.display().to_string()))?;
    let first = source.dump().load(0)?;
    let (w, h) = (first.width(), first.height());
    let color = make_color_codec(args.codec, args.jpeg_quality, w, h)?;
    let encoder = FrameEncoder::new(color, args.depth_codec, intrinsics, args.snr_db);
    let run_id = args.run_id.unwrap_or_else(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_millis() as u64)
    });
    let hello = pb::SessionHello {
        robot_id: args.robot_id.clone(),
        auth_token: String::new(),
        capabilities: vec![
            format!("color:{:?}", args.codec).to_lowercase(),
            format!("depth:{}", args.depth_codec.name()),
        ],
        color_codec: encoder.color_codec() as i32,
        depth_codec: encoder.depth_codec().id() as i32,
        model_id: String::new(),
        model_sha256: Vec::new(),
        width: w,
        height: h,
        run_id,
    };
    let cfg = StreamConfig {
        uplink: UplinkConfig {
            url: args.cloud.clone(),
            token,
            hello,
            window: args.window,
            max_retries: args.max_retries,
            backoff_initial: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
        },
        queue_capacity: args.queue,
        progress: !args.json,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let summary = runtime
        .block_on(pipeline::stream(Box::new(source), encoder, cfg))
        .with_context(|| format!("streaming to {}", args.cloud))?;
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary.table());
    }
    if summary.frames_rejected > 0 {
        bail!("the cloud rejected {} frames", summary.frames_rejected);
    }
    Ok(())
}

fn read_token(path: &Path) -> Result<String> {
    let token = std::fs::read_to_string(path)
        .with_context(|| format!("reading token file {}", path.display()))?;
    let token = token.trim().to_string();
    if token.is_empty() {
        bail!("token file {} is empty", path.display());
    }
    Ok(token)
}
