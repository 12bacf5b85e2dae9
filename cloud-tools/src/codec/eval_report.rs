//! `eval`'s outputs beside its JSON: the PNG plots and the text tables.

use std::collections::BTreeMap;
use std::path::Path;

use semlink_nn::plot::{line_plot, Series};
use serde::Serialize;

use super::eval_cmd::{internal, parse_size};
use semlink_cloud::CloudResult;

#[derive(Debug, Clone, Serialize)]
pub struct RdPoint {
    pub label: String,
    pub bytes_per_frame: f64,
    pub bpp: f64,
    pub psnr_db: f64,
    pub ms_ssim: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PointRatio {
    pub label: String,
    pub psnr_db: f64,
    pub bytes_per_frame: f64,
    /// JPEG bytes ÷ ours at this PSNR, when JPEG's measured qualities reach it.
    pub ratio: Option<f64>,
    /// JPEG's smallest file (its lowest quality, at a higher PSNR than ours when `ratio`
    /// is missing) ÷ ours.
    pub smallest_jpeg_ratio: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub size: String,
    /// Edge encode (tract, 1 thread; libtorch 1 thread for Deep-JSCC).
    pub encode_ms: f64,
    /// Cloud decode (libtorch, 1 thread).
    pub decode_ms: f64,
    /// Bits (or real channel uses, one BPSK bit-time each) per frame.
    pub bits: f64,
    /// Link rate (Mbit/s) → encode + transmit + decode, ms.
    pub end_to_end_ms: BTreeMap<String, f64>,
}

#[derive(Debug, Serialize)]
pub struct EvalReport {
    pub frames: usize,
    pub psnr_vs_snr: BTreeMap<String, BTreeMap<String, f64>>,
    pub ms_ssim_vs_snr: BTreeMap<String, BTreeMap<String, f64>>,
    pub rd: BTreeMap<String, Vec<RdPoint>>,
    /// JPEG bytes ÷ ours at our best operating point's PSNR (log-bytes interpolated).
    pub jpeg_bytes_ratio_at_equal_psnr: Option<f64>,
    /// Where the ratio was taken: our point and the JPEG bytes there.
    pub ratio_at: Option<(RdPoint, f64)>,
    /// Every operating point of ours against JPEG.
    pub jpeg_ratio_per_point: Vec<PointRatio>,
    /// Every operating point of ours against H.264 (coded as a stream).
    pub h264_ratio_per_point: Vec<H264Ratio>,
    pub encode_ms_640x480: BTreeMap<String, f64>,
    pub time_vs_size: BTreeMap<String, Vec<Timing>>,
    /// Share of the K codes used on the test frames, per VQ model.
    pub codebook_usage: BTreeMap<String, f64>,
    /// Our grids' bytes per frame packed, entropy-coded alone, and as a stream
    /// (the wire's, which `rd` uses), per model.
    pub codeword_bytes: BTreeMap<String, super::eval_codewords::CodewordBytes>,
    /// Rate-aware code choice: model → its stream at each tolerance (PSNR over
    /// the whole stream, as H.264's).
    pub rate_aware: BTreeMap<String, Vec<super::eval_codewords::RateAwarePoint>>,
    pub models: BTreeMap<String, String>,
    /// Rate–task curves: method → operating points with their ATE and mIoU.
    pub task: BTreeMap<String, Vec<super::eval_task::TaskPoint>>,
    pub plots: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct H264Ratio {
    pub label: String,
    pub psnr_db: f64,
    pub bytes_per_frame: f64,
    /// H.264 bytes ÷ ours at this PSNR (above 1: ours needs fewer), when
    /// H.264's measured quantizers reach it.
    pub ratio: Option<f64>,
    /// H.264's smallest stream (its highest measured quantizer; qp 51 is the
    /// largest H.264 has, so no H.264 stream of this keyframe interval is
    /// smaller) ÷ ours, and that stream's PSNR: where `ratio` is missing
    /// because ours is below H.264's range, this is what H.264 can do instead.
    pub smallest_h264_ratio: Option<f64>,
    pub smallest_h264_psnr_db: Option<f64>,
}

/// One curve per codec, and for ours one per model — its nearest-code point
/// and its rate-aware points (labelled `<model>-t<T>`) on one line — so that no
/// line joins one model's points to another's. `(method, label, point)`.
fn curves<'a>(points: impl Iterator<Item = (&'a str, &'a str, Option<(f64, f64)>)>) -> Vec<Series> {
    let mut by_curve: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (method, label, point) in points {
        let curve = if method.starts_with("ours") {
            match label.rsplit_once("-t") {
                Some((model, t)) if t.parse::<f32>().is_ok() => model.to_string(),
                _ => label.to_string(),
            }
        } else {
            method.to_string()
        };
        by_curve.entry(curve).or_default().extend(point);
    }
    by_curve
        .into_iter()
        .filter(|(_, pts)| !pts.is_empty())
        .map(|(name, mut pts)| {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series::new(name, pts)
        })
        .collect()
}

pub(super) fn write_plots(
    out: &Path,
    psnr: &BTreeMap<String, BTreeMap<String, f64>>,
    ssim: &BTreeMap<String, BTreeMap<String, f64>>,
    rd: &BTreeMap<String, Vec<RdPoint>>,
    timing: &BTreeMap<String, Vec<Timing>>,
    task: &BTreeMap<String, Vec<super::eval_task::TaskPoint>>,
) -> CloudResult<Vec<String>> {
    std::fs::create_dir_all(out).map_err(|e| internal(format!("{}: {e}", out.display())))?;
    let by_snr = |m: &BTreeMap<String, BTreeMap<String, f64>>| -> Vec<Series> {
        m.iter()
            .map(|(k, v)| {
                let mut pts: Vec<(f64, f64)> = v
                    .iter()
                    .filter_map(|(s, p)| s.parse().ok().map(|s: f64| (s, *p)))
                    .collect();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                Series::new(k.clone(), pts)
            })
            .collect()
    };
    let mut written = Vec::new();
    let mut plot = |name: &str, title: &str, x: &str, y: &str, s: &[Series]| -> CloudResult<()> {
        let p = out.join(name);
        line_plot(&p, title, x, y, s)?;
        written.push(p.display().to_string());
        Ok(())
    };
    plot(
        "psnr_vs_snr.png",
        "PSNR vs channel SNR (TUM fr1/rpy)",
        "SNR (dB)",
        "PSNR (dB)",
        &by_snr(psnr),
    )?;
    plot(
        "ms_ssim_vs_snr.png",
        "MS-SSIM vs channel SNR",
        "SNR (dB)",
        "MS-SSIM",
        &by_snr(ssim),
    )?;
    let rd_series = curves(rd.iter().flat_map(|(method, v)| {
        v.iter().map(move |p| {
            (
                method.as_str(),
                p.label.as_str(),
                Some((p.bpp.log10(), p.psnr_db)),
            )
        })
    }));
    plot(
        "rd.png",
        "rate-distortion, no channel errors (ours: a curve per model, rate tolerance 0 and up)",
        "log10 bits per pixel",
        "PSNR (dB)",
        &rd_series,
    )?;
    let t_series: Vec<Series> = timing
        .iter()
        .map(|(k, v)| {
            let pts = v
                .iter()
                .filter_map(|t| {
                    parse_size(&t.size)
                        .ok()
                        .map(|(w, h)| ((w * h) as f64 / 1e6, t.encode_ms))
                })
                .collect();
            Series::new(k.clone(), pts)
        })
        .collect();
    plot(
        "time_vs_size.png",
        "edge encode time vs image size (1 thread)",
        "megapixels",
        "ms per frame",
        &t_series,
    )?;
    let task_series = |y: fn(&super::eval_task::TaskPoint) -> Option<f64>| -> Vec<Series> {
        curves(task.iter().flat_map(|(method, v)| {
            v.iter().map(move |p| {
                let point = p.bytes_per_frame.zip(y(p)).map(|(b, v)| (b.log10(), v));
                (method.as_str(), p.label.as_str(), point)
            })
        }))
    };
    if !task.is_empty() {
        plot(
            "ate_vs_bytes.png",
            "tracking ATE vs colour bytes (track on the test dump)",
            "log10 bytes per frame",
            "ATE RMSE (cm)",
            &task_series(|p| p.ate_rmse_m.map(|m| m * 100.0)),
        )?;
        let miou = task_series(|p| p.miou.map(|m| m * 100.0));
        if !miou.is_empty() {
            plot(
                "miou_vs_bytes.png",
                "segmentation mIoU vs colour bytes",
                "log10 bytes per frame",
                "mIoU (%)",
                &miou,
            )?;
        }
    }
    Ok(written)
}

impl EvalReport {
    pub fn table(&self) -> String {
        let mut s = format!("{} test frames\n\nPSNR (dB) vs channel SNR\n", self.frames);
        let snrs: Vec<String> = self
            .psnr_vs_snr
            .values()
            .next()
            .map(|v| {
                let mut k: Vec<String> = v.keys().cloned().collect();
                k.sort_by(|a, b| {
                    a.parse::<f64>()
                        .unwrap_or(0.0)
                        .total_cmp(&b.parse::<f64>().unwrap_or(0.0))
                });
                k
            })
            .unwrap_or_default();
        s.push_str(&format!("{:<22}", "method"));
        for k in &snrs {
            s.push_str(&format!("{:>9}", format!("{k} dB")));
        }
        s.push('\n');
        for (table, name) in [
            (&self.psnr_vs_snr, "PSNR"),
            (&self.ms_ssim_vs_snr, "MS-SSIM"),
        ] {
            if name == "MS-SSIM" {
                s.push_str("\nMS-SSIM vs channel SNR\n");
            }
            for (m, v) in table {
                s.push_str(&format!("{m:<22}"));
                for k in &snrs {
                    s.push_str(&format!("{:>9.3}", v.get(k).copied().unwrap_or(f64::NAN)));
                }
                s.push('\n');
            }
        }
        s.push_str("\nrate-distortion (no channel errors)\nmethod   point                  bytes/frame      bpp   PSNR dB  MS-SSIM\n");
        for (m, pts) in &self.rd {
            for p in pts {
                s.push_str(&format!(
                    "{m:<8} {:<22} {:>11.0} {:>8.4} {:>9.2} {:>8.4}\n",
                    p.label, p.bytes_per_frame, p.bpp, p.psnr_db, p.ms_ssim
                ));
            }
        }
        match (&self.jpeg_bytes_ratio_at_equal_psnr, &self.ratio_at) {
            (Some(r), Some((p, j))) => s.push_str(&format!(
                "JPEG needs {j:.0} bytes for our best point's {:.2} dB ({}, {:.0} bytes): {r:.1}x ours\n",
                p.psnr_db, p.label, p.bytes_per_frame
            )),
            _ => s.push_str("JPEG bytes at our PSNR: outside JPEG's measured range (see rd)\n"),
        }
        for p in &self.jpeg_ratio_per_point {
            s.push_str(&format!(
                "  {:<22} {:.2} dB, {:.0} bytes: JPEG at equal PSNR {}, JPEG's smallest file {:.1}x\n",
                p.label,
                p.psnr_db,
                p.bytes_per_frame,
                p.ratio.map_or("below JPEG's range".into(), |r| format!("{r:.1}x")),
                p.smallest_jpeg_ratio
            ));
        }
        for p in &self.h264_ratio_per_point {
            s.push_str(&format!(
                "  {:<22} {:.2} dB, {:.0} bytes: H.264 at equal PSNR {}{}\n",
                p.label,
                p.psnr_db,
                p.bytes_per_frame,
                p.ratio
                    .map_or("outside H.264's range".into(), |r| format!("{r:.2}x ours")),
                p.smallest_h264_ratio
                    .zip(p.smallest_h264_psnr_db)
                    .map_or(String::new(), |(r, db)| format!(
                        ", H.264's smallest stream {r:.2}x ({db:.2} dB)"
                    )),
            ));
        }
        s.push_str("\ntime per frame: encode (edge, 1 thread) / decode (cloud, 1 thread) ms, bits; end-to-end ms at link Mbit/s\n");
        for (m, ts) in &self.time_vs_size {
            for t in ts {
                let e2e: Vec<String> = t
                    .end_to_end_ms
                    .iter()
                    .map(|(r, v)| format!("{r}: {v:.1}"))
                    .collect();
                s.push_str(&format!(
                    "{m:<22} {:<10} {:>8.2} {:>8.2} {:>10.0}  {}\n",
                    t.size,
                    t.encode_ms,
                    t.decode_ms,
                    t.bits,
                    e2e.join("  ")
                ));
            }
        }
        if !self.task.is_empty() {
            s.push_str("\nrate-task: each operating point through track (and eval-seg)\nmethod   point        bytes/frame   PSNR dB   ATE cm   mIoU %\n");
            let f = |v: Option<f64>, scale: f64, width: usize, prec: usize| {
                v.map_or(format!("{:>width$}", "-"), |x| {
                    format!("{:>width$.prec$}", x * scale)
                })
            };
            for (m, pts) in &self.task {
                for p in pts {
                    s.push_str(&format!(
                        "{m:<8} {:<12} {} {} {} {}\n",
                        p.label,
                        f(p.bytes_per_frame, 1.0, 11, 0),
                        f(p.psnr_db, 1.0, 9, 2),
                        f(p.ate_rmse_m, 100.0, 8, 2),
                        f(p.miou, 100.0, 8, 1),
                    ));
                }
            }
        }
        s.push_str("\ncodeword grids, bytes per frame: packed / entropy-coded alone / as a stream (the wire's)\n");
        for (m, c) in &self.codeword_bytes {
            s.push_str(&format!(
                "{m:<22} {:>8.0} {:>8.0} {:>8.0}\n",
                c.packed_bytes_per_frame, c.intra_bytes_per_frame, c.stream_bytes_per_frame
            ));
        }
        if !self.rate_aware.is_empty() {
            s.push_str("\nrate-aware code choice, the whole stream: tolerance, bytes/frame, PSNR dB, MS-SSIM, cells moved\n");
            for (m, pts) in &self.rate_aware {
                for p in pts {
                    s.push_str(&format!(
                        "{m:<22} {:>5} {:>8.0} {:>7.2} {:>7.3} {:>6.1} %\n",
                        p.tolerance,
                        p.bytes_per_frame,
                        p.psnr_db,
                        p.ms_ssim,
                        p.cells_moved * 100.0
                    ));
                }
            }
        }
        s.push_str("\ncodebook use on the test frames\n");
        for (m, u) in &self.codebook_usage {
            s.push_str(&format!("{m:<22} {:.1} %\n", u * 100.0));
        }
        s.push_str(&format!("plots: {}\n", self.plots.join(", ")));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::curves;

    #[test]
    fn each_model_is_one_curve_from_its_nearest_codes_through_its_tolerances() {
        let points = [
            ("h264", "qp51", Some((-1.6, 24.5))),
            ("h264", "qp46", Some((-1.5, 26.6))),
            ("ours", "ours", Some((-1.8, 23.7))),
            ("ours", "ours-d8-k256", Some((-1.3, 25.8))),
            ("ours-rate-aware", "ours-t1", Some((-2.0, 23.1))),
            ("ours-rate-aware", "ours-d8-k256-t2.5", Some((-1.6, 24.9))),
            ("raw", "raw", None),
        ];
        let series = curves(points.into_iter());
        let names: Vec<&str> = series.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["h264", "ours", "ours-d8-k256"]);
        assert_eq!(series[1].points, [(-2.0, 23.1), (-1.8, 23.7)]);
        assert_eq!(series[2].points, [(-1.6, 24.9), (-1.3, 25.8)]);
    }
}
