//! `semlink-cloud`: the semlink cloud service.

use std::ffi::OsString;
use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use semlink_cloud::localize::{evaluate, read_tum, LoopMeasure, TrackerConfig};
use semlink_cloud::pipeline::offline::{
    track_dump, ColourPath, FrameSelection, TrackCodec, TrackOutputs,
};
use semlink_cloud::pipeline::registration::{ColourRegistration, DumpCamera};
use semlink_cloud::pipeline::replay::{H264Args, LearnedArgs};
use semlink_cloud::server::{serve, ServerConfig};

#[derive(Parser)]
#[command(
    name = "semlink-cloud",
    version,
    about = "semlink cloud service",
    after_help = "Offline tools (run by semlink-cloud-tools, the same flags): train, eval, export, \
                  train-seg, pseudo-label, eval-seg, bench-octree. `semlink-cloud <tool> --help` \
                  shows each."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Receive edge streams (gRPC) and serve /healthz, /metrics, /sessions (HTTP) on one port.
    Serve {
        #[arg(long, default_value = "127.0.0.1:50051")]
        listen: SocketAddr,
        /// File holding the shared bearer token: it opens every robot's sessions.
        #[arg(long, required_unless_present = "robot_tokens")]
        token_file: Option<PathBuf>,
        /// Per-robot tokens: lines `robot_id sha256_hex_of_token` (`#` comments); a
        /// token opens only its robot's sessions (PERMISSION_DENIED otherwise).
        /// Re-read on SIGHUP.
        #[arg(long)]
        robot_tokens: Option<PathBuf>,
        /// Received frames are written here as TUM-layout dumps: OUT/<robot>/run-<id>/.
        #[arg(long)]
        out: PathBuf,
        /// Colour–depth pairing bound in ms.
        #[arg(long, default_value_t = 20.0)]
        max_diff_ms: f64,
        /// Models served to edges: MODELS/<id>/manifest.json + the encoder it names.
        #[arg(long)]
        models: Option<PathBuf>,
        /// Track each run (localization thread) and write its trajectory.txt.
        #[arg(long)]
        localize: bool,
        /// Build each run's semantic map live (localization, segmentation, fusion; implies
        /// --localize): served at /runs/<robot>/<run>/map.{ply,ot,png} and in the viewer at /.
        #[arg(long)]
        map: bool,
        #[command(flatten)]
        seg: semlink_cloud::segment::SegmenterChoice,
        /// Voxel size of the live map (`--map`).
        #[arg(long, default_value_t = 0.05)]
        resolution_m: f64,
        /// Depth readings farther than this are not mapped (`--map`).
        #[arg(long, default_value_t = 4.0)]
        max_depth_m: f64,
        /// When segmentation is behind (`--map`): `newest` (also `keyframes-first`) takes
        /// the newest waiting keyframe, else the newest frame, and skips the rest;
        /// `every-frame` makes the stream wait so that every frame is mapped.
        #[arg(long, value_enum, default_value = "newest")]
        map_policy: semlink_cloud::pipeline::stages::SkipPolicy,
        /// Seconds between saves of each run's live map (`map.semlink` beside its dump,
        /// temp file + rename), so a crash loses at most this much; 0: only when the run
        /// ends (`--map`).
        #[arg(long, default_value_t = semlink_cloud::pipeline::live_map::DEFAULT_MAP_SNAPSHOT_S)]
        map_snapshot_s: u64,
        /// Segmentation threads all runs share, each with a copy of the model (`--map`;
        /// default: one per core): robots past this many share them, their frames
        /// skipped by --map-policy.
        #[arg(long, default_value_t = semlink_cloud::segment::pool::default_seg_threads())]
        seg_threads: usize,
        /// Threads that every run's stages share, per pool (tracking; mapping, below
        /// tracking's priority): the runs' workers, localization, loop closing and
        /// mapping are tasks on them (default: one per core).
        #[arg(long, default_value_t = semlink_cloud::pipeline::stage_pool::default_stage_threads())]
        stage_threads: usize,
        /// Serve over TLS: the certificate chain (PEM, leaf first); needs --tls-key.
        #[arg(long, requires = "tls_key")]
        tls_cert: Option<PathBuf>,
        /// The certificate's private key (PEM).
        #[arg(long, requires = "tls_cert")]
        tls_key: Option<PathBuf>,
        /// Mutual TLS: accept only clients with a certificate this CA (PEM) signed.
        #[arg(long, requires = "tls_cert")]
        client_ca: Option<PathBuf>,
        /// Streams open at once; more are refused (RESOURCE_EXHAUSTED).
        #[arg(long, default_value_t = semlink_cloud::limits::DEFAULT_MAX_SESSIONS)]
        max_sessions: usize,
        /// Runs with a worker at once (their stages share the --stage-threads).
        #[arg(long, default_value_t = semlink_cloud::limits::DEFAULT_MAX_RUNS)]
        max_runs: usize,
        /// Runs of one robot at once.
        #[arg(long, default_value_t = semlink_cloud::limits::DEFAULT_MAX_RUNS_PER_ROBOT)]
        max_runs_per_robot: usize,
        /// Seconds without a session after which a run is finished: its worker
        /// ends and its final trajectory is written (a later reconnect starts afresh).
        #[arg(long, default_value_t = 60)]
        run_idle_s: u64,
    },
    /// Track a recorded dump offline (through a colour codec) and write the trajectory.
    Track {
        #[arg(long)]
        dump: PathBuf,
        #[arg(long, value_enum, default_value = "raw")]
        codec: TrackCodec,
        #[arg(long, default_value_t = 90)]
        jpeg_quality: u8,
        #[command(flatten)]
        learned: LearnedArgs,
        #[command(flatten)]
        h264: H264Args,
        /// Only the first N frames (after --stride).
        #[arg(long)]
        frames: Option<usize>,
        /// Every N-th frame: the same scene passed N times faster (fr1/rpy's later, faster
        /// motion from its first seconds).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=30))]
        stride: u64,
        /// The trajectory, as a TUM file (camera to world).
        #[arg(long)]
        out: PathBuf,
        /// Plot the error against ground truth over time to this PNG (loop closures and
        /// relocalizations marked), with the numbers in a CSV beside it.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Track without loop closure (odometry only), for comparison.
        #[arg(long)]
        no_loop_closure: bool,
        /// Pose-graph edges between keyframes sharing at least this many map points
        /// (ORB-SLAM's essential graph); 0: odometry and loop edges only.
        #[arg(long, default_value_t = TrackerConfig::default().covisibility_edge_min_shared)]
        covisibility_edges: usize,
        /// Thumbnail similarity (-1..1) a loop candidate needs before it is verified
        /// by PnP; at the default 0 the thumbnail mostly ranks them (0.6 missed two of
        /// 7-Scenes' three revisits, see the README).
        #[arg(long, default_value_t = TrackerConfig::default().loop_min_similarity,
              value_parser = parse_similarity)]
        loop_min_similarity: f32,
        /// Also refine every PnP pose by ICP on the depth images.
        #[arg(long)]
        icp_refine: bool,
        /// How a loop's relative pose is measured after PnP: motion-only BA, the
        /// tracker's own refinement (the default), BA with the depth's
        /// point-to-plane terms in the same solve, or ICP alone (the tracker
        /// before 2026-12-25), for comparison (see the README).
        #[arg(long, value_enum, default_value_t = TrackerConfig::default().loop_measure)]
        loop_measure: LoopMeasure,
        /// Local bundle adjustment after each keyframe, on its own thread (off by
        /// default: it measured worse, see the README).
        #[arg(long)]
        local_ba: bool,
        /// PnP against the reference keyframe first and the local map only when that
        /// fails (the tracker before the local map), for comparison.
        #[arg(long)]
        keyframe_first: bool,
        /// Keep OpenCV's PnP refinement of the local map's pose instead of
        /// motion-only BA with the frame's depth, for comparison.
        #[arg(long)]
        no_motion_ba: bool,
        /// The colour camera's rolling-shutter readout (first row to last), ms,
        /// instead of the dump's (`rolling_shutter_ms` in its camera.txt; TUM
        /// freiburg1: 25); 0 tracks the frames as a global shutter's.
        #[arg(long, value_parser = readout_ms)]
        rolling_shutter_ms: Option<f64>,
        /// A camera file to read the dump with instead of its camera.txt (same
        /// keys; a colour camera there registers colour to depth).
        #[arg(long)]
        camera: Option<PathBuf>,
        /// Register colour to depth: `auto` by the camera file's colour camera,
        /// or, where it declares none, one estimated from the dump's depth and
        /// colour edges when it lines them up clearly better (7-Scenes' Kinect);
        /// `off` takes depth as registered.
        #[arg(long, value_enum, default_value = "auto")]
        colour_registration: ColourRegistration,
        #[arg(long)]
        json: bool,
    },
    /// Map a recorded dump: localization, segmentation and mapping threads; writes
    /// map.ot (OctoMap ColorOcTree), map.ply, map.png, map.semlink and trajectory.txt.
    Map(semlink_cloud::pipeline::offline_map::MapArgs),
    /// ATE and RPE of a trajectory against ground truth (TUM files).
    EvalTrajectory {
        #[arg(long)]
        gt: PathBuf,
        #[arg(long)]
        est: PathBuf,
        /// Timestamp matching bound in ms.
        #[arg(long, default_value_t = 20.0)]
        max_diff_ms: f64,
        #[arg(long)]
        json: bool,
    },
    /// An offline tool (see below): run by `semlink-cloud-tools` beside this binary.
    #[command(external_subcommand)]
    Tool(Vec<OsString>),
}

/// `--rolling-shutter-ms`: a readout within what a header may declare.
fn readout_ms(v: &str) -> Result<f64, String> {
    let ms: f64 = v.parse().map_err(|e| format!("{e}"))?;
    let max = semlink_proto::convert::MAX_ROLLING_SHUTTER_S * 1000.0;
    if (0.0..=max).contains(&ms) {
        Ok(ms)
    } else {
        Err(format!("must be 0 ..= {max} ms"))
    }
}

fn main() -> Result<()> {
    semlink_cloud::cli::omp_passive();
    semlink_cloud::cli::init_tracing();
    match Cli::parse().command {
        Command::Map(args) => {
            let report = semlink_cloud::pipeline::offline_map::map_dump(&args, !args.json)
                .with_context(|| format!("mapping {}", args.dump.display()))?;
            print_report(args.json, &report, |r| r.table())
        }
        Command::Tool(args) => run_tool(args),
        Command::Track {
            dump,
            codec,
            jpeg_quality,
            learned,
            h264,
            frames,
            stride,
            out,
            plot,
            no_loop_closure,
            covisibility_edges,
            loop_min_similarity,
            icp_refine,
            loop_measure,
            local_ba,
            keyframe_first,
            no_motion_ba,
            rolling_shutter_ms,
            camera,
            colour_registration,
            json,
        } => {
            let selection = FrameSelection {
                limit: frames,
                stride: stride as usize,
            };
            let outputs = TrackOutputs {
                trajectory: out.clone(),
                plot,
                progress: !json,
            };
            let cfg = TrackerConfig {
                loop_closure: !no_loop_closure,
                covisibility_edge_min_shared: covisibility_edges,
                loop_min_similarity,
                icp_refine,
                loop_measure,
                local_ba,
                local_map_first: !keyframe_first,
                motion_only_ba: !no_motion_ba,
                rolling_shutter_s: rolling_shutter_ms.map(|ms| ms / 1000.0),
                ..TrackerConfig::default()
            };
            let report = ColourPath::new(codec, jpeg_quality, &learned, &h264)
                .and_then(|colour| {
                    let camera = DumpCamera {
                        file: camera,
                        registration: colour_registration,
                    };
                    track_dump(&dump, &camera, codec, colour, selection, &outputs, cfg)
                })
                .with_context(|| format!("tracking {}", dump.display()))?;
            if json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
                eprintln!("trajectory written to {}", out.display());
            }
            Ok(())
        }
        Command::EvalTrajectory {
            gt,
            est,
            max_diff_ms,
            json,
        } => {
            if !(0.0..=1000.0).contains(&max_diff_ms) {
                bail!("--max-diff-ms must be within 0..1000");
            }
            let g = read_tum(&gt).with_context(|| format!("reading {}", gt.display()))?;
            let e = read_tum(&est).with_context(|| format!("reading {}", est.display()))?;
            let err = evaluate(&g, &e, (max_diff_ms * 1e6) as u64);
            if err.matched < 2 {
                bail!(
                    "only {} poses of {} match {} within {max_diff_ms} ms",
                    err.matched,
                    est.display(),
                    gt.display()
                );
            }
            if json {
                println!("{}", serde_json::to_string(&err)?);
            } else {
                print!("{}", err.table());
            }
            Ok(())
        }
        Command::Serve {
            listen,
            token_file,
            robot_tokens,
            out,
            max_diff_ms,
            models,
            localize,
            map,
            seg,
            resolution_m,
            max_depth_m,
            map_policy,
            map_snapshot_s,
            seg_threads,
            stage_threads,
            tls_cert,
            tls_key,
            client_ca,
            max_sessions,
            max_runs,
            max_runs_per_robot,
            run_idle_s,
        } => {
            if max_sessions == 0 || max_runs == 0 || max_runs_per_robot == 0 {
                bail!("--max-sessions, --max-runs and --max-runs-per-robot must be at least 1");
            }
            let tls = match (tls_cert, tls_key) {
                (Some(cert), Some(key)) => Some(semlink_cloud::tls::TlsFiles {
                    cert,
                    key,
                    client_ca,
                }),
                _ => None,
            };
            if !(0.005..=1.0).contains(&resolution_m) {
                bail!("--resolution-m must be within 0.005..1");
            }
            let max_seg_threads = semlink_cloud::segment::pool::MAX_SEG_THREADS;
            if !(1..=max_seg_threads).contains(&seg_threads) {
                bail!("--seg-threads must be within 1..={max_seg_threads}");
            }
            semlink_cloud::pipeline::stage_pool::configure(stage_threads)?;
            // Started now, not on first use by whichever stage needs it (the map's
            // ray casting, the solvers), and named: the service's threads are all
            // there from the start.
            rayon::ThreadPoolBuilder::new()
                .thread_name(|i| format!("rayon-{i}"))
                .build_global()
                .context("starting the rayon threads")?;
            if !(0.1..=100.0).contains(&max_depth_m) {
                bail!("--max-depth-m must be within 0.1..100");
            }
            let map = map.then_some(semlink_cloud::pipeline::live_map::MapSettings {
                segmenter: seg,
                seg_threads,
                resolution_m,
                max_depth_m,
                policy: map_policy,
                snapshot_every: (map_snapshot_s > 0)
                    .then(|| std::time::Duration::from_secs(map_snapshot_s)),
            });
            let token = match &token_file {
                Some(f) => {
                    let token = std::fs::read_to_string(f)
                        .with_context(|| format!("reading token file {}", f.display()))?;
                    if token.trim().is_empty() {
                        bail!("token file {} is empty", f.display());
                    }
                    Some(token)
                }
                None => None,
            };
            if !(0.0..=1000.0).contains(&max_diff_ms) {
                bail!("--max-diff-ms must be within 0..1000");
            }
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            runtime.block_on(async {
                let shutdown = async {
                    // systemd stops with SIGTERM, a terminal with Ctrl-C.
                    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    {
                        Ok(mut term) => {
                            tokio::select! {
                                _ = tokio::signal::ctrl_c() => {}
                                _ = term.recv() => {}
                            }
                        }
                        Err(_) => {
                            let _ = tokio::signal::ctrl_c().await;
                        }
                    }
                    tracing::info!("shutting down");
                };
                let cfg = ServerConfig {
                    listen,
                    token,
                    robot_tokens,
                    out,
                    max_diff_ns: (max_diff_ms * 1e6) as u64,
                    models,
                    localize,
                    map,
                    tls,
                    limits: semlink_cloud::limits::Limits {
                        max_sessions,
                        max_runs,
                        max_runs_per_robot,
                    },
                    run_idle: std::time::Duration::from_secs(run_idle_s),
                };
                serve(cfg, shutdown).await.context("semlink-cloud serve")
            })
        }
    }
}

fn print_report<T: serde::Serialize>(
    json: bool,
    report: &T,
    table: impl Fn(&T) -> String,
) -> Result<()> {
    Ok(semlink_cloud::cli::print_report(json, report, table)?)
}

/// The offline tools, in their own binary so that the service does not carry them (nor
/// the simulator they use): `semlink-cloud eval ...` runs `semlink-cloud-tools eval ...`,
/// as `git foo` runs `git-foo`.
const TOOLS: &[&str] = &[
    "train",
    "eval",
    "export",
    "train-seg",
    "pseudo-label",
    "eval-seg",
    "bench-octree",
];

const TOOLS_BINARY: &str = "semlink-cloud-tools";

fn run_tool(args: Vec<OsString>) -> Result<()> {
    use std::os::unix::process::CommandExt;
    let name = args.first().map(|a| a.to_string_lossy().into_owned());
    let Some(name) = name.filter(|n| TOOLS.contains(&n.as_str())) else {
        bail!(
            "unknown command {:?}: see `semlink-cloud --help`",
            args.first()
                .map(|a| a.to_string_lossy())
                .unwrap_or_default()
        );
    };
    let exe = std::env::current_exe().context("finding this binary")?;
    let tools = exe.with_file_name(TOOLS_BINARY);
    if !tools.is_file() {
        bail!(
            "`{name}` is an offline tool in {TOOLS_BINARY}, which is not installed beside {} \
             (cargo build -p semlink-cloud-tools)",
            exe.display()
        );
    }
    let err = std::process::Command::new(&tools).args(&args).exec();
    Err(err).with_context(|| format!("running {}", tools.display()))
}

/// A cosine similarity: a finite value in -1..=1.
fn parse_similarity(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|e| format!("{e}"))?;
    // The range holds no NaN or infinity.
    if (-1.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not a similarity in -1..=1"))
    }
}
