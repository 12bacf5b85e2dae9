//! `semlink-cloud-tools`: semlink's offline tools (training, evaluation, benchmarks),
//! apart from the service. `semlink-cloud <tool>` runs this binary, so both
//! `semlink-cloud eval ...` and `semlink-cloud-tools eval ...` work.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use semlink_cloud::cli::print_report as print;

#[derive(Parser)]
#[command(
    name = "semlink-cloud-tools",
    version,
    about = "semlink offline tools: train and evaluate the codec and the segmentation net, benchmark the map"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train a colour codec (ours, its ablation, VQ-VAE, Deep-JSCC) into a model directory.
    Train(semlink_cloud_tools::codec::train_cmd::TrainCodecArgs),
    /// The learned codec vs Deep-JSCC, VQ-VAE and JPEG on a test dump: PSNR/MS-SSIM vs SNR,
    /// rate-distortion, time vs image size; tables and PNG plots.
    Eval(semlink_cloud_tools::codec::eval_cmd::EvalArgs),
    /// Export a trained VQ codec's edge half to ONNX (encoder.onnx) and check it in tract.
    Export(semlink_cloud_tools::codec::export_cmd::ExportArgs),
    /// Train the segmentation net on labelled dumps (semlink-sim) into a model directory.
    TrainSeg(semlink_cloud_tools::segment::train_cmd::TrainSegArgs),
    /// Geometric pseudo-labels (floor, walls, table tops from plane fits) for a real dump
    /// with ground-truth poses, written as a labelled dump for train-seg.
    PseudoLabel(semlink_cloud_tools::segment::pseudo::PseudoLabelArgs),
    /// Per-class IoU and mIoU of a segmentation model on labelled dumps.
    EvalSeg(semlink_cloud_tools::segment::eval_cmd::EvalSegArgs),
    /// Time the octree map's scan insertion against liboctomap on the same clouds.
    BenchOctree(semlink_cloud_tools::bench_octree::BenchOctreeArgs),
}

fn main() -> Result<()> {
    semlink_cloud::cli::omp_passive();
    semlink_cloud::cli::init_tracing();
    match Cli::parse().command {
        Command::Train(args) => {
            let report = semlink_cloud_tools::codec::train_cmd::train_codec(&args, !args.json)
                .context("train")?;
            print_report(args.json, &report, |r| {
                format!(
                    "{}: {} training images, {} iterations in {:.0} s\nheld-out PSNR (dB) by path and SNR: {}\ncodebook use: {}\nmodel written to {}\n",
                    r.model_id,
                    r.train_images,
                    r.iterations,
                    r.seconds,
                    r.val_psnr_db,
                    r.codebook_usage.map_or("-".into(), |u| format!("{:.1} %", u * 100.0)),
                    r.model_dir
                )
            })
        }
        Command::Eval(args) => {
            let report = semlink_cloud_tools::codec::eval_cmd::eval(&args, !args.json)
                .with_context(|| format!("evaluating on {}", args.dump.display()))?;
            print_report(args.json, &report, |r| r.table())
        }
        Command::Export(args) => {
            let report = semlink_cloud_tools::codec::export_cmd::export(&args)
                .with_context(|| format!("exporting {}", args.model.display()))?;
            print_report(args.json, &report, |r| {
                format!(
                    "{}: {} ({} bytes){}\n",
                    r.model_id,
                    r.encoder_file,
                    r.encoder_bytes,
                    r.parity.as_ref().map_or(String::new(), |p| format!(
                        "; tract vs libtorch: {:.3} % identical indices over {} codes of {} frames",
                        p.identical_share * 100.0,
                        p.indices,
                        p.frames
                    ))
                )
            })
        }
        Command::TrainSeg(args) => {
            let report = semlink_cloud_tools::segment::train_cmd::train_seg(&args, !args.json)
                .context("train-seg")?;
            print_report(args.json, &report, |r| {
                format!(
                    "{}: {} training frames, {} iterations in {:.0} s, final loss {:.3}\n{}model written to {}\n",
                    r.model_id,
                    r.train_frames,
                    r.iterations,
                    r.seconds,
                    r.final_loss,
                    r.evaluation.table(),
                    r.model_dir
                )
            })
        }
        Command::PseudoLabel(args) => {
            let report = semlink_cloud_tools::segment::pseudo::pseudo_label(&args, !args.json)
                .with_context(|| format!("pseudo-labelling {}", args.dump.display()))?;
            print_report(args.json, &report, |r| r.table())
        }
        Command::EvalSeg(args) => {
            let report = semlink_cloud_tools::segment::eval_cmd::eval_seg(&args, !args.json)
                .context("eval-seg")?;
            print_report(args.json, &report, |r| {
                format!(
                    "{} frames, segmentation median {:.1} ms\n{}",
                    r.frames,
                    r.segment_ms_median,
                    r.report.table()
                )
            })
        }
        Command::BenchOctree(args) => {
            let report = semlink_cloud_tools::bench_octree::run(&args).context("bench-octree")?;
            if args.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
    }
}

fn print_report<T: serde::Serialize>(
    json: bool,
    report: &T,
    table: impl Fn(&T) -> String,
) -> Result<()> {
    Ok(print(json, report, table)?)
}
