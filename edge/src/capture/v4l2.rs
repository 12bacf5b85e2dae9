//! V4L2 colour cameras (feature `v4l2`): any UVC webcam, YUYV or MJPEG.
//! V4L2 gives colour only; semlink needs depth with every frame, so a V4L2
//! camera is always paired with a depth stream (see [`super::PairedSource`]).
//!
//! Capture runs on its own thread (the mmap stream borrows the device) and
//! hands frames over a small channel, dropping the newest when the pipeline
//! is behind; conversion from the camera's format happens on this side.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::video::Capture;
use v4l::{Format, FourCC};

use super::convert::{mjpeg_to_rgb, yuyv_to_rgb, HostClock};
use super::pair::{ColorStream, StampedColor};
use super::probe::{Camera, CameraMode};
use crate::{EdgeError, EdgeResult};

#[derive(Debug, Clone)]
pub struct V4l2Config {
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

/// The camera's buffer format, as negotiated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelLayout {
    Yuyv { stride: usize },
    Mjpeg,
}

impl PixelLayout {
    fn of(fmt: &Format) -> EdgeResult<Self> {
        match &fmt.fourcc.repr {
            b"YUYV" => Ok(Self::Yuyv {
                stride: fmt.stride as usize,
            }),
            b"MJPG" => Ok(Self::Mjpeg),
            other => Err(EdgeError::Source(format!(
                "the camera offers {}, semlink reads YUYV or MJPG",
                String::from_utf8_lossy(other)
            ))),
        }
    }

    pub fn convert(self, buf: &[u8], width: u32, height: u32) -> EdgeResult<image::RgbImage> {
        Ok(match self {
            Self::Yuyv { stride } => yuyv_to_rgb(buf, width, height, stride)?,
            Self::Mjpeg => mjpeg_to_rgb(buf, width, height)?,
        })
    }
}

struct RawBuffer {
    device_us: u64,
    bytes: Vec<u8>,
}

pub struct V4l2ColorStream {
    buffers: Receiver<EdgeResult<RawBuffer>>,
    layout: PixelLayout,
    width: u32,
    height: u32,
    clock: HostClock,
    describe: String,
    dropped: Arc<AtomicU64>,
}

fn io(what: &str, device: &str, e: std::io::Error) -> EdgeError {
    EdgeError::Source(format!("V4L2 {device}: {what}: {e}"))
}

impl V4l2ColorStream {
    pub fn open(cfg: &V4l2Config) -> EdgeResult<Self> {
        let dev = Device::with_path(&cfg.device).map_err(|e| io("open", &cfg.device, e))?;
        // Prefer YUYV (no decode cost); fall back to MJPEG, which UVC cameras
        // often need for higher rates.
        let mut fmt = dev
            .format()
            .map_err(|e| io("read the format", &cfg.device, e))?;
        fmt.width = cfg.width;
        fmt.height = cfg.height;
        fmt.fourcc = FourCC::new(b"YUYV");
        let mut got = dev
            .set_format(&fmt)
            .map_err(|e| io("set the format", &cfg.device, e))?;
        if got.fourcc != FourCC::new(b"YUYV") {
            fmt.fourcc = FourCC::new(b"MJPG");
            got = dev
                .set_format(&fmt)
                .map_err(|e| io("set the format", &cfg.device, e))?;
        }
        if (got.width, got.height) != (cfg.width, cfg.height) {
            return Err(EdgeError::Source(format!(
                "V4L2 {}: asked for {}x{}, the camera gives {}x{} (see `semlink-edge probe`)",
                cfg.device, cfg.width, cfg.height, got.width, got.height
            )));
        }
        let layout = PixelLayout::of(&got)?;
        let _ = dev.set_params(&v4l::video::capture::Parameters::with_fps(cfg.fps));
        let (tx, rx) = mpsc::sync_channel(2);
        let dropped = Arc::new(AtomicU64::new(0));
        {
            let dropped = Arc::clone(&dropped);
            let name = cfg.device.clone();
            std::thread::Builder::new()
                .name("v4l2".into())
                .spawn(move || capture(dev, &name, tx, &dropped))
                .map_err(|e| EdgeError::Source(format!("cannot start the V4L2 thread: {e}")))?;
        }
        Ok(Self {
            buffers: rx,
            layout,
            width: cfg.width,
            height: cfg.height,
            clock: HostClock::default(),
            describe: format!("V4L2 {}", cfg.device),
            dropped,
        })
    }
}

fn capture(dev: Device, name: &str, tx: SyncSender<EdgeResult<RawBuffer>>, dropped: &AtomicU64) {
    let mut stream = match MmapStream::with_buffers(&dev, Type::VideoCapture, 4) {
        Ok(s) => s,
        Err(e) => {
            let _ = tx.send(Err(io("start streaming", name, e)));
            return;
        }
    };
    loop {
        let item = match stream.next() {
            Ok((buf, meta)) => {
                let used = (meta.bytesused as usize).min(buf.len());
                let ts = meta.timestamp;
                Ok(RawBuffer {
                    device_us: (ts.sec as u64).saturating_mul(1_000_000) + ts.usec as u64,
                    bytes: buf[..used].to_vec(),
                })
            }
            Err(e) => Err(io("capture", name, e)),
        };
        let failed = item.is_err();
        match tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => return,
        }
        if failed {
            return;
        }
    }
}

impl ColorStream for V4l2ColorStream {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn next_color(&mut self) -> EdgeResult<Option<StampedColor>> {
        let Ok(raw) = self.buffers.recv() else {
            return Ok(None);
        };
        let raw = raw?;
        let rgb = self.layout.convert(&raw.bytes, self.width, self.height)?;
        Ok(Some(StampedColor {
            stamp_ns: self.clock.to_unix_ns(raw.device_us),
            rgb,
        }))
    }
}

pub fn probe() -> EdgeResult<Vec<Camera>> {
    let mut cams = Vec::new();
    for node in v4l::context::enum_devices() {
        let path = node.path().display().to_string();
        let Ok(dev) = Device::with_path(node.path()) else {
            continue;
        };
        let mut modes = Vec::new();
        for desc in dev.enum_formats().unwrap_or_default() {
            for size in dev.enum_framesizes(desc.fourcc).unwrap_or_default() {
                for d in size.size.to_discrete() {
                    let fps = dev
                        .enum_frameintervals(desc.fourcc, d.width, d.height)
                        .unwrap_or_default()
                        .into_iter()
                        .filter_map(|fi| match fi.interval {
                            v4l::frameinterval::FrameIntervalEnum::Discrete(f)
                                if f.numerator > 0 =>
                            {
                                Some(f.denominator as f32 / f.numerator as f32)
                            }
                            _ => None,
                        })
                        .collect();
                    modes.push(CameraMode {
                        stream: "colour".into(),
                        format: desc.fourcc.to_string(),
                        width: d.width,
                        height: d.height,
                        fps,
                    });
                }
            }
        }
        cams.push(Camera {
            backend: "v4l2",
            uri: path,
            name: node.name().unwrap_or_default(),
            modes,
        });
    }
    Ok(cams)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_from_negotiated_formats() {
        let yuyv = Format::new(640, 480, FourCC::new(b"YUYV"));
        assert!(matches!(
            PixelLayout::of(&yuyv),
            Ok(PixelLayout::Yuyv { .. })
        ));
        let mjpg = Format::new(640, 480, FourCC::new(b"MJPG"));
        assert_eq!(PixelLayout::of(&mjpg).ok(), Some(PixelLayout::Mjpeg));
        let h264 = Format::new(640, 480, FourCC::new(b"H264"));
        assert!(PixelLayout::of(&h264).is_err());
    }

    #[test]
    fn yuyv_buffer_converts_at_the_negotiated_stride() {
        let layout = PixelLayout::Yuyv { stride: 8 };
        let buf = [
            235u8, 128, 235, 128, 16, 128, 16, 128, 235, 128, 235, 128, 16, 128, 16, 128,
        ];
        let rgb = layout.convert(&buf, 4, 2).expect("converts");
        assert_eq!(rgb.get_pixel(0, 1).0, [255, 255, 255]);
        assert_eq!(rgb.get_pixel(3, 1).0, [0, 0, 0]);
    }
}
