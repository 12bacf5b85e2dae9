//! `semlink-sim`: procedural RGB-D scenes with labels and ground truth.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use semlink_sim::prelude::*;
use semlink_sim::sequence::class_shares;

#[derive(Parser)]
#[command(
    name = "semlink-sim",
    version,
    about = "Procedural RGB-D indoor scenes with semantic labels, written as TUM-layout dumps"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct Common {
    /// Output directory (must be empty or absent unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Frames per sequence (30 fps).
    #[arg(long)]
    frames: u64,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Hand-held shake on top of the path: roll, pitch and yaw oscillations peaking
    /// at this rate about each camera axis, rad/s (TUM fr1/rpy turns at up to ~1).
    #[arg(long, default_value_t = 0.0, value_parser = parse_shake)]
    shake_rad_s: f64,
    /// Write into a non-empty output directory.
    #[arg(long)]
    force: bool,
    /// Print one JSON object instead of the text summary.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Write one sequence (one room) to --out.
    Generate(Common),
    /// Write --sequences sequences, one room each, to OUT/seq-000, seq-001, ...
    GenerateSet {
        #[command(flatten)]
        common: Common,
        #[arg(long)]
        sequences: u64,
    },
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match Cli::parse().command {
        Command::Generate(c) => {
            let cfg = config(&c);
            tracing::info!(out = %c.out.display(), frames = c.frames, seed = c.seed, "generating a sequence");
            let bar = progress_bar(c.frames);
            let summary = generate_sequence(&c.out, &cfg, c.force, |n| bar.set_position(n))
                .with_context(|| format!("generating {}", c.out.display()))?;
            bar.finish_and_clear();
            if c.json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                print_sequence(&c.out, &summary);
            }
        }
        Command::GenerateSet {
            common: c,
            sequences,
        } => {
            let cfg = config(&c);
            tracing::info!(out = %c.out.display(), sequences, frames = c.frames, seed = c.seed, "generating a set");
            let bar = progress_bar(c.frames * sequences);
            let summary = generate_set(&c.out, sequences, &cfg, c.force, |n| bar.set_position(n))
                .with_context(|| format!("generating the set {}", c.out.display()))?;
            bar.finish_and_clear();
            if c.json {
                println!("{}", serde_json::to_string(&summary)?);
            } else {
                for (k, s) in summary.sequences.iter().enumerate() {
                    print_sequence(&c.out.join(format!("seq-{k:03}")), s);
                }
                println!(
                    "set: {} sequences, {} frames in {:.1} s",
                    summary.sequences.len(),
                    summary.frames,
                    summary.seconds
                );
                print_shares(&summary.class_pixel_share);
            }
        }
    }
    Ok(())
}

fn config(c: &Common) -> SequenceConfig {
    SequenceConfig {
        width: c.width,
        height: c.height,
        frames: c.frames,
        seed: c.seed,
        shake_mrad_s: (c.shake_rad_s * 1e3).round() as u32,
    }
}

fn parse_shake(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if (0.0..=10.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} rad/s is outside 0..=10"))
    }
}

fn progress_bar(total: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames, {per_sec}, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

fn print_sequence(dir: &Path, s: &SequenceSummary) {
    let m = &s.ms_per_frame;
    println!(
        "{}: {} frames {}x{} (seed {}) in {:.1} s; per frame: render {:.1} ms, depth {:.1} ms, write {:.1} ms",
        dir.display(),
        s.frames,
        s.width,
        s.height,
        s.seed,
        s.seconds,
        m.render,
        m.depth,
        m.write
    );
    print_shares(&class_shares(&s.counts));
}

fn print_shares(shares: &std::collections::BTreeMap<String, f64>) {
    let order = SimClass::ALL.iter().map(|c| c.name()).chain(["unlabelled"]);
    let parts: Vec<String> = order
        .filter_map(|name| {
            shares
                .get(name)
                .map(|s| format!("{name} {:.1}%", 100.0 * s))
        })
        .collect();
    println!("  class pixel share: {}", parts.join(", "));
}
