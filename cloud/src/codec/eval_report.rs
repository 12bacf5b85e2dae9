//! `eval`'s outputs beside its JSON: the PNG plots and the text tables.

use std::collections::BTreeMap;
use std::path::Path;

use semlink_nn::plot::{line_plot, Series};

use super::eval_cmd::{internal, parse_size, EvalReport, RdPoint, Timing};
use crate::CloudResult;

pub(super) fn write_plots(
    out: &Path,
    psnr: &BTreeMap<String, BTreeMap<String, f64>>,
    ssim: &BTreeMap<String, BTreeMap<String, f64>>,
    rd: &BTreeMap<String, Vec<RdPoint>>,
    timing: &BTreeMap<String, Vec<Timing>>,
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
    let rd_series: Vec<Series> = rd
        .iter()
        .map(|(k, v)| {
            let mut pts: Vec<(f64, f64)> = v.iter().map(|p| (p.bpp.log10(), p.psnr_db)).collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series::new(k.clone(), pts)
        })
        .collect();
    plot(
        "rd.png",
        "rate-distortion, no channel errors",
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
        s.push_str("\ncodebook use on the test frames\n");
        for (m, u) in &self.codebook_usage {
            s.push_str(&format!("{m:<22} {:.1} %\n", u * 100.0));
        }
        s.push_str(&format!("plots: {}\n", self.plots.join(", ")));
        s
    }
}
