//! `semlink-edge`: stream a recorded or live RGB-D source to the semlink cloud.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use semlink_edge::agent::{self, RunOptions};
use semlink_edge::capture::{self, DumpSource, Pace};
use semlink_edge::config::{self, EdgeConfig, SourceKind};
use semlink_edge::encode::ColorChoice;
use semlink_edge::service;
use semlink_edge::uplink::UplinkStats;
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::tum::TumDump;

/// OpenH264 is C++: the static musl agent links Debian's cross libstdc++.a,
/// which was built against glibc and reads glibc's `__libc_single_threaded`
/// (2.32+) to skip atomics in a single-threaded process. musl has no such
/// variable; 0 ("may be multi-threaded") keeps libstdc++ on its always-correct
/// atomic paths. Only read, never written, by libstdc++.
#[cfg(target_env = "musl")]
#[allow(unsafe_code)] // `no_mangle` names the symbol libstdc++.a links against.
#[no_mangle]
pub static __libc_single_threaded: std::ffi::c_char = 0;

#[derive(Parser)]
#[command(name = "semlink-edge", version, about = "semlink edge agent")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run as configured (the systemd service): `run --config /etc/semlink/edge.toml`.
    Run {
        #[arg(long, default_value = "/etc/semlink/edge.toml")]
        config: PathBuf,
        #[arg(long)]
        run_id: Option<u64>,
        #[arg(long)]
        json: bool,
    },
    /// Stream a TUM-layout dump to the cloud (options as flags, no config file).
    Stream(Box<StreamArgs>),
    /// List the cameras this build can open, and their modes.
    Probe {
        #[arg(long)]
        json: bool,
    },
    /// Print the documented default configuration, or check a configuration file.
    Config {
        /// Check this file instead of printing the defaults.
        #[arg(long)]
        check: Option<PathBuf>,
    },
    /// Fetch and verify the configured encoder model into the cache, then exit.
    FetchModel {
        #[arg(long, default_value = "/etc/semlink/edge.toml")]
        config: PathBuf,
    },
    /// Bytes and time per frame of every colour and depth codec on a dump.
    Bench {
        #[arg(long)]
        dump: PathBuf,
        /// Use only the first N associated frames.
        #[arg(long)]
        frames: Option<usize>,
        /// A learned model's `manifest.json` (repeatable): its encoder is timed as
        /// the agent runs it.
        #[arg(long = "model")]
        models: Vec<PathBuf>,
        /// The channel SNR (dB) the learned encoders encode for.
        #[arg(long, default_value_t = semlink_edge::config::DEFAULT_SNR_DB)]
        snr_db: f32,
        /// The learned encoders' rate-aware code choice, as `stream --rate-tolerance`.
        #[arg(long, default_value_t = semlink_rgbd::color::codeword_choice::DEFAULT_RATE_TOLERANCE)]
        rate_tolerance: f32,
        /// Print one JSON object instead of tables.
        #[arg(long)]
        json: bool,
    },
    /// Record a source to a TUM-layout dump (lossless PNGs): a dump, or the
    /// source of a config file (a camera, an .oni recording).
    Record {
        #[arg(long, conflicts_with = "config", required_unless_present = "config")]
        dump: Option<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Stop after this many frames (a live camera never ends by itself).
        #[arg(long)]
        frames: Option<usize>,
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
    /// H.264 quantizer, 0 (best) ..= 51 (smallest).
    #[arg(long, default_value_t = semlink_rgbd::color::h264::DEFAULT_QP)]
    h264_qp: u8,
    /// H.264 and the learned codec: a keyframe every this many frames (0: only the first and when the cloud asks).
    #[arg(long, default_value_t = semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL)]
    keyframe_interval: u32,
    /// raw, png, rvl-zstd or palette-rc
    #[arg(long, default_value = "palette-rc")]
    depth_codec: DepthCodecKind,
    #[arg(long, value_enum, default_value = "recorded")]
    pace: Pace,
    /// Play the dump this many times, its stamps moved on each time (0: until stopped).
    #[arg(long, default_value_t = 1)]
    loops: u32,
    /// With `--pace recorded`: play at this speed (0.5: half the recorded frame rate).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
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
    /// Store-and-forward: with `--pace recorded`, what the full queue would drop goes
    /// to this directory and is sent after reconnecting, oldest first.
    #[arg(long)]
    spool_dir: Option<PathBuf>,
    #[arg(long, default_value_t = semlink_edge::spool::DEFAULT_SPOOL_MAX_MB)]
    spool_max_mb: u64,
    #[arg(long, default_value_t = semlink_edge::spool::DEFAULT_SPOOL_MAX_AGE_S)]
    spool_max_age_s: u64,
    #[arg(long, default_value_t = 8)]
    window: usize,
    #[arg(long, default_value_t = 10)]
    max_retries: u32,
    /// Channel SNR to encode for, in dB (used by the learned codec).
    #[arg(long, default_value_t = 20.0)]
    snr_db: f32,
    /// The learned codec: a cell takes the code its grid coder sends cheaply (the
    /// previous frame's, a neighbour's) when it is within this many of the frame's
    /// mean quantization errors of the nearest (0: always the nearest).
    #[arg(long, default_value_t = semlink_rgbd::color::codeword_choice::DEFAULT_RATE_TOLERANCE)]
    rate_tolerance: f32,
    /// Fetch and verify this encoder model from the cloud before streaming.
    #[arg(long)]
    model: Option<String>,
    /// Where fetched models are kept.
    #[arg(long, default_value = "/var/lib/semlink-edge/models")]
    model_cache: PathBuf,
    /// PEM CA bundle for an https:// cloud.
    #[arg(long)]
    ca_file: Option<PathBuf>,
    /// PEM certificate for a cloud that asks for one (mutual TLS); needs --client-key.
    #[arg(long, requires = "client_key")]
    client_cert: Option<PathBuf>,
    /// PEM private key of --client-cert.
    #[arg(long, requires = "client_cert")]
    client_key: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

impl StreamArgs {
    fn to_config(&self) -> Result<EdgeConfig> {
        let mut cfg = EdgeConfig {
            robot_id: self.robot_id.clone(),
            ..EdgeConfig::default()
        };
        cfg.cloud.url = self.cloud.clone();
        cfg.cloud.token_credential = String::new();
        cfg.cloud.token_file = self.token_file.clone();
        cfg.cloud.ca_file = self.ca_file.clone().unwrap_or_default();
        cfg.cloud.client_cert = self.client_cert.clone().unwrap_or_default();
        cfg.cloud.client_key = self.client_key.clone().unwrap_or_default();
        cfg.source.kind = SourceKind::Dump;
        cfg.source.dump = self.dump.clone();
        cfg.source.pace = self.pace;
        cfg.source.loops = self.loops;
        cfg.source.rate = self.rate;
        cfg.source.max_diff_ms = self.max_diff_ms;
        cfg.encode.codec = self.codec;
        cfg.encode.jpeg_quality = self.jpeg_quality;
        cfg.encode.h264_qp = self.h264_qp;
        cfg.encode.keyframe_interval = self.keyframe_interval;
        cfg.encode.depth_codec = self.depth_codec.name();
        cfg.encode.snr_db = self.snr_db;
        cfg.encode.rate_tolerance = self.rate_tolerance;
        cfg.uplink.queue = self.queue;
        cfg.uplink.spool_dir = self.spool_dir.clone().unwrap_or_default();
        cfg.uplink.spool_max_mb = self.spool_max_mb;
        cfg.uplink.spool_max_age_s = self.spool_max_age_s;
        cfg.uplink.window = self.window;
        cfg.uplink.max_retries = self.max_retries;
        cfg.model.id = self.model.clone().unwrap_or_default();
        cfg.model.cache_dir = self.model_cache.clone();
        cfg.validate().map_err(anyhow::Error::msg)?;
        Ok(cfg)
    }
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        // No colour codes in the journal or in a log file.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match Cli::parse().command {
        Command::Run {
            config,
            run_id,
            json,
        } => {
            let cfg = EdgeConfig::load(&config)?;
            let token = cfg.read_token()?;
            run_agent(cfg, token, run_id, json)
        }
        Command::Stream(args) => {
            let cfg = args.to_config()?;
            let token = config::read_token_file(&args.token_file)?;
            run_agent(cfg, token, args.run_id, args.json)
        }
        Command::Probe { json } => {
            let report = capture::probe::probe();
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
        Command::Config { check: None } => {
            print!("{}", config::DEFAULT_TOML);
            Ok(())
        }
        Command::Config { check: Some(path) } => {
            EdgeConfig::load(&path)?;
            eprintln!("{}: ok", path.display());
            Ok(())
        }
        Command::FetchModel { config } => {
            let cfg = EdgeConfig::load(&config)?;
            let token = cfg.read_token()?;
            let Some(spec) = agent::model_spec(&cfg, &token) else {
                bail!("{}: no [model] id configured", config.display());
            };
            let model = semlink_edge::model::obtain(&spec)?;
            println!(
                "{} {} ({})",
                model.manifest.encoder_sha256,
                model.encoder_path.display(),
                model.origin
            );
            Ok(())
        }
        Command::Bench {
            dump,
            frames,
            models,
            snr_db,
            rate_tolerance,
            json,
        } => {
            let dump =
                TumDump::open(&dump).with_context(|| format!("opening dump {}", dump.display()))?;
            let opts = semlink_edge::bench::BenchOptions {
                max_frames: frames,
                models,
                snr_db,
                rate_tolerance,
                progress: !json,
            };
            let report = semlink_edge::bench::run(&dump, &opts)?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
        Command::Record {
            dump,
            config,
            frames,
            out,
        } => {
            let mut source: Box<dyn capture::RgbdSource> = match (dump, config) {
                (Some(dump), _) => Box::new(DumpSource::open(
                    &dump,
                    semlink_rgbd::tum::DEFAULT_MAX_DIFF_NS,
                    Pace::Fast,
                )?),
                (None, Some(config)) => agent::open_source(&EdgeConfig::load(&config)?.source)?,
                (None, None) => bail!("give --dump or --config"),
            };
            let n = capture::record(source.as_mut(), frames, &out)
                .with_context(|| format!("recording to {}", out.display()))?;
            eprintln!("recorded {n} frames to {}", out.display());
            Ok(())
        }
    }
}

fn run_agent(cfg: EdgeConfig, token: String, run_id: Option<u64>, json: bool) -> Result<()> {
    let url = cfg.cloud.url.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let stop = Arc::new(AtomicBool::new(false));
    let stats = Arc::new(UplinkStats::default());
    let summary = runtime.block_on(async {
        let _notifier = service::spawn_notifier(Arc::clone(&stats));
        tokio::spawn(stop_on_signal(Arc::clone(&stop)));
        agent::run(
            cfg,
            token,
            RunOptions {
                progress: !json && !service::under_systemd(),
                run_id,
                stop,
                stats,
            },
        )
        .await
    });
    service::stopping();
    let summary = summary.with_context(|| format!("streaming to {url}"))?;
    if json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary.table());
    }
    if summary.frames_rejected > 0 {
        bail!("the cloud rejected {} frames", summary.frames_rejected);
    }
    Ok(())
}

/// SIGTERM (systemd stop) or Ctrl-C: stop reading the source and let the
/// frames already read go out; a second signal exits at once.
async fn stop_on_signal(stop: Arc<AtomicBool>) {
    #[cfg(unix)]
    let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(t) => t,
        Err(e) => {
            tracing::warn!(error = %e, "cannot watch SIGTERM");
            return;
        }
    };
    for round in 0..2 {
        #[cfg(unix)]
        tokio::select! {
            _ = term.recv() => {}
            _ = tokio::signal::ctrl_c() => {}
        }
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
        if round == 0 {
            tracing::info!("stopping: sending the frames already read");
            service::stopping();
            stop.store(true, Ordering::Relaxed);
        } else {
            tracing::warn!("second signal: exiting now");
            std::process::exit(130);
        }
    }
}
