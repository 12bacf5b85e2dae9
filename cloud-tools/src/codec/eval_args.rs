//! `semlink-cloud eval`'s flags.

use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The test dump (e.g. ../shared/data/tum_fr1_rpy_head).
    #[arg(long)]
    pub dump: PathBuf,
    /// Codec model directories; by default every one under models/codec/.
    #[arg(long, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Frames evaluated, spread evenly over the dump.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 5.0, 10.0, 15.0, 20.0])]
    pub snrs: Vec<f64>,
    #[arg(long, value_delimiter = ',', default_values_t = [1u8, 2, 3, 5, 10, 20, 30, 50, 70, 90, 95])]
    pub jpeg_qualities: Vec<u8>,
    /// JPEG quality on the noisy digital channel (PSNR vs SNR).
    #[arg(long, default_value_t = 50)]
    pub jpeg_channel_quality: u8,
    /// H.264 quantizers for the rate–distortion curve.
    #[arg(long, value_delimiter = ',', default_values_t = [18u8, 22, 26, 30, 34, 38, 42, 46, 51])]
    pub h264_qps: Vec<u8>,
    /// H.264 quantizer on the noisy digital channel (PSNR vs SNR).
    #[arg(long, default_value_t = 38)]
    pub h264_channel_qp: u8,
    /// H.264: a keyframe every this many frames.
    #[arg(long, default_value_t = semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL)]
    pub keyframe_interval: u32,
    /// H.264 codes this many of the dump's first frames, consecutively.
    #[arg(long, default_value_t = 300)]
    pub h264_frames: usize,
    /// Rate–task curves: JPEG qualities tracked (and segmented).
    #[arg(long, value_delimiter = ',', default_values_t = [10u8, 50, 90])]
    pub task_jpeg_qualities: Vec<u8>,
    /// Rate–task curves: H.264 quantizers tracked (and segmented).
    #[arg(long, value_delimiter = ',', default_values_t = [26u8, 34, 42])]
    pub task_h264_qps: Vec<u8>,
    /// Labelled dumps (label.txt) for the rate–task curves' mIoU; none: no mIoU.
    #[arg(long, num_args = 1..)]
    pub task_seg_dump: Vec<PathBuf>,
    /// The segmenter the rate–task curves' mIoU is measured with.
    #[command(flatten)]
    pub segmenter: semlink_cloud::segment::SegmenterChoice,
    /// Rate-aware code choice: each model's stream again at these tolerances
    /// (in mean quantization errors; `semlink-edge stream --rate-tolerance`).
    #[arg(long, value_delimiter = ',', default_values_t = [1.0f32, 2.0, 3.0])]
    pub rate_tolerances: Vec<f32>,
    /// Rate–task curves: rate-aware tolerances tracked (and segmented), for the
    /// models with SNR attention and their own encoder.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0f32, 2.0])]
    pub task_rate_tolerances: Vec<f32>,
    /// Skip the rate–task curves (they track the dump once per operating point).
    #[arg(long)]
    pub no_task: bool,
    #[arg(long, value_delimiter = ',', default_values = ["160x120", "320x240", "640x480", "1280x960"])]
    pub sizes: Vec<String>,
    /// Link rates for the transmit time, Mbit/s.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 5.0, 10.0, 20.0])]
    pub links_mbps: Vec<f64>,
    /// Plots go here (psnr_vs_snr.png, ms_ssim_vs_snr.png, rd.png, time_vs_size.png).
    #[arg(long, default_value = "eval-out")]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

impl EvalArgs {
    /// H.264 at quantizer `qp` with this run's keyframe interval.
    pub(super) fn h264(&self, qp: u8) -> semlink_rgbd::color::H264Settings {
        semlink_rgbd::color::H264Settings {
            qp,
            keyframe_interval: self.keyframe_interval,
        }
    }
}
