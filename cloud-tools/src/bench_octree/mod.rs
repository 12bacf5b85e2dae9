//! `semlink-cloud bench-octree`: our scan insertion against liboctomap's
//! `OcTree::insertPointCloud` on the same clouds, at several resolutions.
//!
//! Both sides get the same `f32` points and origins (written to a file that
//! `tests/octomap/bench_insert` reads), the same maximum range, ray casting
//! on. Only the insertion calls are timed on either side. The trees are then
//! compared: leaf counts, and the `.ot` bytes each writes, which are equal
//! when the trees are (the check that both did the same work).

mod clouds;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

pub use clouds::{resolve_dump, scans_from_dump, write_cloud_file, Scan};

use semlink_cloud::octree::insert::OccupancyOctree;
use semlink_cloud::octree::occupancy::OccupancyParams;
use semlink_cloud::octree::scan::{InsertConfig, InsertStats};
use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct BenchOctreeArgs {
    /// TUM-layout dump with groundtruth.txt (default: ../shared/data/tum_fr1_rpy_head,
    /// else the tests/fixtures/tum_fr1_rpy_5 fixture).
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// Depth frames to insert (the first N with a ground-truth pose).
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Leaf sizes in metres, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0.05,0.02")]
    pub resolutions: Vec<f64>,
    /// Points farther away only clear free space up to this range.
    #[arg(long, default_value_t = 5.0)]
    pub max_range_m: f64,
    /// Every S-th pixel in each direction.
    #[arg(long, default_value_t = 2)]
    pub stride: usize,
    /// tests/octomap/bench_insert (default: $CARGO_TARGET_DIR or
    /// ~/.cache/semlink/target, then octomap/bench_insert).
    #[arg(long)]
    pub octomap_bench: Option<PathBuf>,
    /// Time ours only.
    #[arg(long)]
    pub skip_octomap: bool,
    /// Rounds of runs (ours 1 thread, all threads, no free space, OctoMap,
    /// interleaved); the fastest of each counts.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// One JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Throughput {
    /// Ours on one thread (the tree is single-threaded; rays too).
    pub ours: f64,
    /// Ours with ray casting on all of rayon's threads.
    pub ours_all_threads: f64,
    /// Ours on one thread without ray casting (occupied cells only).
    pub ours_no_free_space: f64,
    pub octomap: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Pair {
    pub ours: usize,
    pub octomap: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ResolutionReport {
    pub points: usize,
    pub points_per_s: Throughput,
    /// `points_per_s.ours / points_per_s.octomap` (one thread each).
    pub ratio_vs_octomap: Option<f64>,
    pub ratio_all_threads_vs_octomap: Option<f64>,
    /// Live nodes: ours `Octree::memory_bytes`, OctoMap's `memoryUsage()`.
    pub memory_bytes: Pair,
    /// Everything our map holds (spare capacity and scan buffers included).
    pub ours_allocated_bytes: usize,
    pub leaves: Pair,
    /// `leaves.ours - leaves.octomap`: 0 when both built the same tree.
    pub leaf_difference: Option<i64>,
    pub occupied_leaves: Pair,
    pub nodes: Pair,
    /// Our `.ot` byte for byte equal to liboctomap's `OcTree::write`.
    pub identical_ot: Option<bool>,
    /// Our one-thread run split into its phases (collect cells / update tree).
    pub ours_keys_s: f64,
    pub ours_update_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub dump: String,
    pub frames: usize,
    pub stride: usize,
    pub max_range_m: f64,
    pub points: usize,
    pub threads_all: usize,
    /// The vector instructions our ray casting runs on here: "avx2" or "sse2".
    pub ray_casting_simd: &'static str,
    pub octomap_binary: Option<String>,
    /// Whether liboctomap was built with OpenMP (it runs on OMP_NUM_THREADS=1 here anyway).
    pub octomap_openmp: Option<bool>,
    pub resolutions: BTreeMap<String, ResolutionReport>,
}

fn default_octomap_bench() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/semlink/target"))
        })
        .unwrap_or_else(|| PathBuf::from("target"));
    target.join("octomap/bench_insert")
}

/// Our insertion over all scans: seconds, stats and the map.
fn run_ours(
    scans: &[Scan],
    res: f64,
    cfg: &InsertConfig,
) -> CloudResult<(f64, InsertStats, OccupancyOctree)> {
    let mut map = OccupancyOctree::new(res, OccupancyParams::default())?;
    let mut stats = InsertStats::default();
    let t = Instant::now();
    for s in scans {
        stats.add(&map.insert_point_cloud(s.origin, &s.points, cfg)?);
    }
    Ok((t.elapsed().as_secs_f64(), stats, map))
}

/// `bench_insert` on the cloud file (writing its tree to `ot`); its JSON.
fn run_octomap(
    bin: &Path,
    clouds: &Path,
    res: f64,
    max_range_m: f64,
    ot: &Path,
) -> CloudResult<serde_json::Value> {
    let out = std::process::Command::new(bin)
        .arg(clouds)
        .arg(res.to_string())
        .arg(max_range_m.to_string())
        .arg("--write-ot")
        .arg(ot)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .map_err(|e| CloudError::Internal(format!("running {}: {e}", bin.display())))?;
    if !out.status.success() {
        return Err(CloudError::Internal(format!(
            "{} failed: {}",
            bin.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    serde_json::from_slice(&out.stdout)
        .map_err(|e| CloudError::Internal(format!("{} printed no JSON: {e}", bin.display())))
}

pub fn run(args: &BenchOctreeArgs) -> CloudResult<BenchReport> {
    let bin = (!args.skip_octomap).then(|| {
        args.octomap_bench
            .clone()
            .unwrap_or_else(default_octomap_bench)
    });
    if let Some(b) = &bin {
        if !b.is_file() {
            return Err(CloudError::Unsupported(format!(
                "{} not found: run tests/octomap/build.sh (needs liboctomap-dev and g++), \
                 pass --octomap-bench PATH, or --skip-octomap",
                b.display()
            )));
        }
    }
    if args
        .resolutions
        .iter()
        .any(|r| !(r.is_finite() && *r > 0.0))
    {
        return Err(CloudError::Unsupported("--resolutions must be > 0".into()));
    }
    if !(args.max_range_m.is_finite() && args.max_range_m > 0.0) {
        return Err(CloudError::Unsupported("--max-range-m must be > 0".into()));
    }
    let dump = resolve_dump(args.dump.as_deref())?;
    let t = Instant::now();
    let scans = scans_from_dump(&dump, args.frames, args.stride)?;
    let points: usize = scans.iter().map(|s| s.points.len()).sum();
    tracing::info!(
        "{} scans, {points} points from {} in {:.1} s",
        scans.len(),
        dump.display(),
        t.elapsed().as_secs_f64()
    );
    let work = std::env::temp_dir().join(format!("semlink-bench-octree-{}", std::process::id()));
    std::fs::create_dir_all(&work)
        .map_err(|e| CloudError::Internal(format!("{}: {e}", work.display())))?;
    let clouds = work.join("clouds.bin");
    let result = (|| {
        if bin.is_some() {
            write_cloud_file(&clouds, &scans)?;
        }
        let progress = !args.json && std::io::IsTerminal::is_terminal(&std::io::stderr());
        let bar = progress.then(|| {
            let b = indicatif::ProgressBar::new(
                (args.resolutions.len() * 4 * args.repeat.max(1)) as u64,
            );
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} runs {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        let step = |msg: String| {
            if let Some(b) = &bar {
                b.set_message(msg);
                b.inc(1);
            }
        };
        let mut resolutions = BTreeMap::new();
        let mut openmp = None;
        for &res in &args.resolutions {
            let one = InsertConfig {
                free_space: true,
                max_range_m: Some(args.max_range_m),
                threads: 1,
            };
            let all = InsertConfig { threads: 0, ..one };
            let nofree = InsertConfig {
                free_space: false,
                ..one
            };
            let ot = work.join(format!("octomap-{res}.ot"));
            // Rounds of all four runs, so that a load change on this machine
            // hits both sides alike; the fastest of each counts.
            let mut best: Option<[f64; 3]> = None;
            let mut ours_run = None;
            let mut octo_best: Option<serde_json::Value> = None;
            for _ in 0..args.repeat.max(1) {
                let (s1, stats, map) = run_ours(&scans, res, &one)?;
                step(format!("{res} m: ours, 1 thread"));
                let (s_all, _, _) = run_ours(&scans, res, &all)?;
                step(format!("{res} m: ours, all threads"));
                let (s_nofree, _, _) = run_ours(&scans, res, &nofree)?;
                step(format!("{res} m: ours, no free space"));
                let b = best.get_or_insert([f64::MAX; 3]);
                if s1 < b[0] {
                    ours_run = Some((stats, map));
                }
                for (slot, secs) in b.iter_mut().zip([s1, s_all, s_nofree]) {
                    *slot = slot.min(secs);
                }
                if let Some(bin) = &bin {
                    let v = run_octomap(bin, &clouds, res, args.max_range_m, &ot)?;
                    let secs = |v: &serde_json::Value| v["seconds"].as_f64().unwrap_or(f64::MAX);
                    if octo_best.as_ref().is_none_or(|o| secs(&v) < secs(o)) {
                        octo_best = Some(v);
                    }
                }
                step(format!("{res} m: octomap"));
            }
            let [s1, s_all, s_nofree] = best.unwrap_or([f64::NAN; 3]);
            let (stats, map) =
                ours_run.ok_or_else(|| CloudError::Internal("no run of ours".into()))?;
            let octo = match octo_best {
                Some(v) => {
                    // Every round builds the same tree: compare the last file.
                    let theirs = std::fs::read(&ot)
                        .map_err(|e| CloudError::Internal(format!("{}: {e}", ot.display())))?;
                    let mut ours = Vec::new();
                    map.write_ot_to(&mut ours)
                        .map_err(|e| CloudError::Internal(e.to_string()))?;
                    openmp = v["openmp"].as_bool();
                    Some((v, ours == theirs))
                }
                None => None,
            };
            let field = |k: &str| {
                octo.as_ref()
                    .and_then(|(v, _)| v[k].as_u64())
                    .map(|x| x as usize)
            };
            let octo_pps = octo.as_ref().and_then(|(v, _)| v["points_per_s"].as_f64());
            let leaves = map.tree().num_leaves();
            let pps = |s: f64| points as f64 / s;
            resolutions.insert(
                format!("{res}"),
                ResolutionReport {
                    points,
                    points_per_s: Throughput {
                        ours: pps(s1),
                        ours_all_threads: pps(s_all),
                        ours_no_free_space: pps(s_nofree),
                        octomap: octo_pps,
                    },
                    ratio_vs_octomap: octo_pps.map(|o| pps(s1) / o),
                    ratio_all_threads_vs_octomap: octo_pps.map(|o| pps(s_all) / o),
                    memory_bytes: Pair {
                        ours: map.memory_bytes(),
                        octomap: field("memory_bytes"),
                    },
                    ours_allocated_bytes: map.allocated_bytes(),
                    leaves: Pair {
                        ours: leaves,
                        octomap: field("leaves"),
                    },
                    leaf_difference: field("leaves").map(|o| leaves as i64 - o as i64),
                    occupied_leaves: Pair {
                        ours: map.num_occupied_leaves(),
                        octomap: field("occupied_leaves"),
                    },
                    nodes: Pair {
                        ours: map.tree().num_nodes(),
                        octomap: field("nodes"),
                    },
                    identical_ot: octo.as_ref().map(|(_, same)| *same),
                    ours_keys_s: stats.keys_s,
                    ours_update_s: stats.update_s,
                },
            );
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        Ok(BenchReport {
            dump: dump.display().to_string(),
            frames: scans.len(),
            stride: args.stride,
            max_range_m: args.max_range_m,
            points,
            threads_all: rayon::current_num_threads(),
            ray_casting_simd: semlink_cloud::octree::raycast::simd_in_use(),
            octomap_binary: bin.as_ref().map(|b| b.display().to_string()),
            octomap_openmp: openmp,
            resolutions,
        })
    })();
    let _ = std::fs::remove_dir_all(&work);
    result
}

impl BenchReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{}: {} frames, stride {}, max range {} m, {} points per resolution; ray casting on \
             both sides (ours in {}); ours on 1 and {} threads; OctoMap OcTree::insertPointCloud single-threaded{}\n",
            self.dump,
            self.frames,
            self.stride,
            self.max_range_m,
            self.points,
            self.ray_casting_simd,
            self.threads_all,
            match self.octomap_openmp {
                Some(false) => " (liboctomap built without OpenMP)",
                Some(true) => " (OMP_NUM_THREADS=1)",
                None => "",
            }
        );
        s += &format!(
            "{:>6} {:>11} {:>11} {:>11} {:>11} {:>7} {:>7} {:>11} {:>11} {:>10} {:>10} {:>6} {:>5}\n",
            "res m", "ours pts/s", "all thr", "no free", "octomap", "ratio", "ratio*", "mem ours",
            "mem octo", "leaves", "octo lvs", "diff", "same"
        );
        let opt_f = |v: Option<f64>, prec: usize| v.map_or("-".into(), |x| format!("{x:.prec$}"));
        let opt_u = |v: Option<usize>| v.map_or("-".into(), |x| x.to_string());
        for (res, r) in &self.resolutions {
            let p = &r.points_per_s;
            s += &format!(
                "{:>6} {:>11.0} {:>11.0} {:>11.0} {:>11} {:>7} {:>7} {:>11} {:>11} {:>10} {:>10} {:>6} {:>5}\n",
                res,
                p.ours,
                p.ours_all_threads,
                p.ours_no_free_space,
                opt_f(p.octomap, 0),
                opt_f(r.ratio_vs_octomap, 2),
                opt_f(r.ratio_all_threads_vs_octomap, 2),
                r.memory_bytes.ours,
                opt_u(r.memory_bytes.octomap),
                r.leaves.ours,
                opt_u(r.leaves.octomap),
                r.leaf_difference.map_or("-".into(), |d| d.to_string()),
                r.identical_ot.map_or("-", |b| if b { "yes" } else { "NO" }),
            );
        }
        s += "ratio: ours on 1 thread / octomap; ratio*: ours on all threads / octomap; \
              same: our .ot equals liboctomap's byte for byte\n";
        s
    }
}
