//! OpenNI2 sources (feature `openni2`): an Asus Xtion / PrimeSense device
//! (colour + depth, depth registered to colour by the device, hardware
//! timestamps), or an `.oni` recording played back without a device.
//!
//! OpenNI2's handles borrow the device, so one thread owns the device and its
//! streams, pairs colour with depth on the device's clock, and hands finished
//! frames over a small channel; a full channel drops the oldest frame (a live
//! camera cannot wait for the uplink), and drops are counted.

use std::cell::RefCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;

use openni2::{Device, OniDepthPixel, OniRGB888Pixel, PixelFormat, SensorType, Stream, VideoMode};
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;

use super::convert::{copy_depth_rows, HostClock};
use super::pair::{ColorStream, DepthStream, PairedSource, StampedColor, StampedDepth};
use super::probe::{Camera, CameraMode};
use super::RgbdSource;
use crate::{EdgeError, EdgeResult};

#[derive(Debug, Clone)]
pub struct OpenNiConfig {
    /// A device URI from `semlink-edge probe`, an `.oni` file, or `None` for the first device.
    pub uri: Option<String>,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// Colour–depth pairing bound on the device clock.
    pub max_diff_ns: u64,
}

fn ni(what: &str, status: openni2::Status) -> EdgeError {
    EdgeError::Source(format!("OpenNI2 {what}: {status}"))
}

fn init() -> EdgeResult<()> {
    openni2::init().map_err(|s| ni("initialise", s))
}

fn open(uri: Option<&str>) -> EdgeResult<Device> {
    match uri {
        Some(u) => Device::open_uri(u).map_err(|s| ni(&format!("open {u}"), s)),
        None => Device::open_default().map_err(|s| ni("open the first device", s)),
    }
}

fn is_file(uri: Option<&str>) -> bool {
    uri.is_some_and(|u| u.ends_with(".oni"))
}

/// Sets the mode asked for, or says which modes the sensor has.
fn set_mode(
    stream: &Stream,
    sensor: &str,
    format: PixelFormat,
    cfg: &OpenNiConfig,
    playback: bool,
) -> EdgeResult<()> {
    if playback {
        // A recording plays in the mode it was recorded in.
        return Ok(());
    }
    let info = stream.sensor_info().map_err(|s| ni(sensor, s))?;
    let wanted = info.video_modes.iter().find(|m| {
        m.pixel_format as i32 == format as i32
            && m.resolution_x == cfg.width as i32
            && m.resolution_y == cfg.height as i32
            && m.fps == cfg.fps as i32
    });
    let Some(mode) = wanted else {
        let have: Vec<String> = info
            .video_modes
            .iter()
            .map(|m| {
                format!(
                    "{:?} {}x{}@{}",
                    m.pixel_format, m.resolution_x, m.resolution_y, m.fps
                )
            })
            .collect();
        return Err(EdgeError::Source(format!(
            "the {sensor} sensor has no {format:?} {}x{}@{} mode; it has: {}",
            cfg.width,
            cfg.height,
            cfg.fps,
            have.join(", ")
        )));
    };
    stream
        .set_video_mode(VideoMode { ..*mode })
        .map_err(|s| ni(&format!("set the {sensor} mode"), s))
}

fn intrinsics_of(stream: &Stream, width: u32, height: u32) -> EdgeResult<Intrinsics> {
    // OpenNI2 reports fields of view, not focal lengths; the principal point is
    // taken at the centre (the Xtion's factory calibration is not exposed).
    let hfov = stream
        .get_horizontal_fov()
        .map_err(|s| ni("field of view", s))? as f64;
    let vfov = stream
        .get_vertical_fov()
        .map_err(|s| ni("field of view", s))? as f64;
    Ok(Intrinsics {
        fx: width as f64 / 2.0 / (hfov / 2.0).tan(),
        fy: height as f64 / 2.0 / (vfov / 2.0).tan(),
        cx: width as f64 / 2.0 - 0.5,
        cy: height as f64 / 2.0 - 0.5,
        distortion: Vec::new(),
        // PIXEL_FORMAT_DEPTH_1_MM.
        depth_scale: 1000.0,
        // OpenNI2 does not say; a camera.txt beside a recording can.
        rolling_shutter_s: 0.0,
    })
}

struct NiColor<'a> {
    stream: &'a Stream<'a>,
    clock: &'a RefCell<HostClock>,
    /// Frames left in a recording: reading past its end would block for ever.
    left: Option<i32>,
}

/// Frames in a recording (`None` for a live device).
fn frames_left(stream: &Stream, playback: bool) -> Option<i32> {
    playback.then(|| stream.get_number_of_frames().unwrap_or(0))
}

/// Counts one frame off a recording; `false` once it has none left.
fn take_one(left: &mut Option<i32>) -> bool {
    match left {
        Some(n) if *n <= 0 => false,
        Some(n) => {
            *n -= 1;
            true
        }
        None => true,
    }
}

impl ColorStream for NiColor<'_> {
    fn describe(&self) -> String {
        "OpenNI2 colour".into()
    }

    fn next_color(&mut self) -> EdgeResult<Option<StampedColor>> {
        if !take_one(&mut self.left) {
            return Ok(None);
        }
        let frame = match self.stream.read_frame::<OniRGB888Pixel>() {
            Ok(f) => f,
            Err(openni2::Status::TimeOut) => return Ok(None),
            Err(s) => return Err(ni("read colour", s)),
        };
        let (w, h) = frame.dimensions();
        let mut rgb = Vec::with_capacity(w as usize * h as usize * 3);
        for p in frame.pixels() {
            rgb.extend_from_slice(&[p.r, p.g, p.b]);
        }
        let rgb = image::RgbImage::from_raw(u32::from(w), u32::from(h), rgb)
            .ok_or_else(|| EdgeError::Source("OpenNI2 colour frame of the wrong size".into()))?;
        Ok(Some(StampedColor {
            stamp_ns: self.clock.borrow_mut().to_unix_ns(frame.timestamp()),
            rgb,
        }))
    }
}

struct NiDepth<'a> {
    stream: &'a Stream<'a>,
    clock: &'a RefCell<HostClock>,
    left: Option<i32>,
}

impl DepthStream for NiDepth<'_> {
    fn describe(&self) -> String {
        "OpenNI2 depth".into()
    }

    fn next_depth(&mut self) -> EdgeResult<Option<StampedDepth>> {
        if !take_one(&mut self.left) {
            return Ok(None);
        }
        let frame = match self.stream.read_frame::<OniDepthPixel>() {
            Ok(f) => f,
            Err(openni2::Status::TimeOut) => return Ok(None),
            Err(s) => return Err(ni("read depth", s)),
        };
        let (w, h) = frame.dimensions();
        let depth = copy_depth_rows(frame.pixels(), u32::from(w), u32::from(h), usize::from(w))?;
        Ok(Some(StampedDepth {
            stamp_ns: self.clock.borrow_mut().to_unix_ns(frame.timestamp()),
            depth,
        }))
    }
}

/// Colour + registered depth from one OpenNI2 device or `.oni` file.
pub struct OpenNiSource {
    frames: Receiver<EdgeResult<RgbdFrame>>,
    intrinsics: Intrinsics,
    describe: String,
    live: bool,
    dropped: Arc<AtomicU64>,
}

impl OpenNiSource {
    pub fn open(cfg: OpenNiConfig) -> EdgeResult<Self> {
        let (tx, rx) = mpsc::sync_channel(2);
        let (ready_tx, ready_rx) = mpsc::channel();
        let dropped = Arc::new(AtomicU64::new(0));
        let describe = format!("OpenNI2 {}", cfg.uri.as_deref().unwrap_or("(first device)"));
        let live = !is_file(cfg.uri.as_deref());
        {
            let dropped = Arc::clone(&dropped);
            std::thread::Builder::new()
                .name("openni2".into())
                .spawn(move || run_rgbd(cfg, tx, ready_tx, &dropped))
                .map_err(|e| EdgeError::Source(format!("cannot start the OpenNI2 thread: {e}")))?;
        }
        let intrinsics = ready_rx.recv().map_err(|_| {
            EdgeError::Source("the OpenNI2 thread ended before it started".into())
        })??;
        Ok(Self {
            frames: rx,
            intrinsics,
            describe,
            live,
            dropped,
        })
    }
}

fn run_rgbd(
    cfg: OpenNiConfig,
    tx: SyncSender<EdgeResult<RgbdFrame>>,
    ready: mpsc::Sender<EdgeResult<Intrinsics>>,
    dropped: &AtomicU64,
) {
    let setup = || -> EdgeResult<_> {
        init()?;
        let device = open(cfg.uri.as_deref())?;
        Ok(device)
    };
    let mut device = match setup() {
        Ok(d) => d,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let playback = is_file(cfg.uri.as_deref());
    if playback {
        // As fast as the pipeline takes frames, once.
        let _ = device.set_playback_speed(-1.0);
        let _ = device.set_playback_repeat_enabled(false);
    } else {
        if let Err(s) = device.set_image_registration(true) {
            let _ = ready.send(Err(ni("turn on depth-to-colour registration", s)));
            return;
        }
        let _ = device.enable_color_depth_sync(true);
    }
    let streams = (|| -> EdgeResult<_> {
        let color = device
            .create_stream(SensorType::COLOR)
            .map_err(|s| ni("open the colour stream", s))?;
        let depth = device
            .create_stream(SensorType::DEPTH)
            .map_err(|s| ni("open the depth stream", s))?;
        set_mode(&color, "colour", PixelFormat::RGB888, &cfg, playback)?;
        set_mode(&depth, "depth", PixelFormat::DEPTH_1_MM, &cfg, playback)?;
        color.start().map_err(|s| ni("start colour", s))?;
        depth.start().map_err(|s| ni("start depth", s))?;
        let mode = color.get_video_mode().map_err(|s| ni("colour mode", s))?;
        let k = intrinsics_of(&color, mode.resolution_x as u32, mode.resolution_y as u32)?;
        Ok((color, depth, k))
    })();
    let (color, depth, k) = match streams {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(k));
    let clock = RefCell::new(HostClock::default());
    let mut pairs = PairedSource::new(
        NiColor {
            stream: &color,
            clock: &clock,
            left: frames_left(&color, playback),
        },
        NiDepth {
            stream: &depth,
            clock: &clock,
            left: frames_left(&depth, playback),
        },
        None,
        cfg.max_diff_ns,
    );
    loop {
        let next = pairs.next_pair();
        let end = matches!(next, Ok(None) | Err(_));
        let item = match next {
            Ok(Some(f)) => Ok(f),
            Ok(None) => break,
            Err(e) => Err(e),
        };
        let sent = if playback {
            tx.send(item).map_err(|_| ())
        } else {
            match tx.try_send(item) {
                Ok(()) => Ok(()),
                Err(TrySendError::Full(_)) => {
                    dropped.fetch_add(1, Ordering::Relaxed);
                    Ok(())
                }
                Err(TrySendError::Disconnected(_)) => Err(()),
            }
        };
        if sent.is_err() || end {
            break;
        }
    }
    color.stop();
    depth.stop();
}

impl RgbdSource for OpenNiSource {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        Some(self.intrinsics.clone())
    }

    fn remaining(&self) -> Option<usize> {
        None
    }

    fn is_live(&self) -> bool {
        self.live
    }

    fn dropped_at_source(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>> {
        match self.frames.recv() {
            Ok(frame) => frame.map(Some),
            // The device thread ends at the end of a recording.
            Err(_) => Ok(None),
        }
    }
}

/// Depth only, from an OpenNI2 device, to pair with a V4L2 colour camera.
pub struct OpenNiDepthStream {
    frames: Receiver<EdgeResult<StampedDepth>>,
    describe: String,
}

impl OpenNiDepthStream {
    pub fn open(cfg: OpenNiConfig) -> EdgeResult<Self> {
        let (tx, rx) = mpsc::sync_channel(4);
        let (ready_tx, ready_rx) = mpsc::channel();
        let describe = format!(
            "OpenNI2 depth {}",
            cfg.uri.as_deref().unwrap_or("(first device)")
        );
        std::thread::Builder::new()
            .name("openni2-depth".into())
            .spawn(move || run_depth(cfg, tx, ready_tx))
            .map_err(|e| EdgeError::Source(format!("cannot start the OpenNI2 thread: {e}")))?;
        ready_rx.recv().map_err(|_| {
            EdgeError::Source("the OpenNI2 thread ended before it started".into())
        })??;
        Ok(Self {
            frames: rx,
            describe,
        })
    }
}

fn run_depth(
    cfg: OpenNiConfig,
    tx: SyncSender<EdgeResult<StampedDepth>>,
    ready: mpsc::Sender<EdgeResult<()>>,
) {
    let opened = (|| -> EdgeResult<_> {
        init()?;
        open(cfg.uri.as_deref())
    })();
    let device = match opened {
        Ok(d) => d,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let started = (|| -> EdgeResult<_> {
        let depth = device
            .create_stream(SensorType::DEPTH)
            .map_err(|s| ni("open the depth stream", s))?;
        set_mode(
            &depth,
            "depth",
            PixelFormat::DEPTH_1_MM,
            &cfg,
            is_file(cfg.uri.as_deref()),
        )?;
        depth.start().map_err(|s| ni("start depth", s))?;
        Ok(depth)
    })();
    let depth = match started {
        Ok(d) => d,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    // Another device's colour is paired on the host clock: stamp on arrival.
    let clock = RefCell::new(HostClock::default());
    let mut reader = NiDepth {
        stream: &depth,
        clock: &clock,
        left: frames_left(&depth, is_file(cfg.uri.as_deref())),
    };
    loop {
        let next = reader.next_depth().map(|d| {
            d.map(|mut d| {
                d.stamp_ns = super::convert::unix_now_ns();
                d
            })
        });
        let item = match next {
            Ok(Some(d)) => Ok(d),
            Ok(None) => break,
            Err(e) => Err(e),
        };
        let end = item.is_err();
        match tx.try_send(item) {
            Ok(()) | Err(TrySendError::Full(_)) => {}
            Err(TrySendError::Disconnected(_)) => break,
        }
        if end {
            break;
        }
    }
    depth.stop();
}

impl DepthStream for OpenNiDepthStream {
    fn describe(&self) -> String {
        self.describe.clone()
    }

    fn next_depth(&mut self) -> EdgeResult<Option<StampedDepth>> {
        match self.frames.recv() {
            Ok(d) => d.map(Some),
            Err(_) => Ok(None),
        }
    }
}

pub fn probe() -> EdgeResult<Vec<Camera>> {
    init()?;
    let mut cams = Vec::new();
    for info in openni2::get_device_list() {
        let mut modes = Vec::new();
        if let Ok(device) = Device::open_uri(&info.uri) {
            for (sensor, name) in [(SensorType::COLOR, "colour"), (SensorType::DEPTH, "depth")] {
                if let Some(si) = device.get_sensor_info(sensor) {
                    for m in si.video_modes {
                        modes.push(CameraMode {
                            stream: name.into(),
                            format: format!("{:?}", m.pixel_format),
                            width: m.resolution_x.max(0) as u32,
                            height: m.resolution_y.max(0) as u32,
                            fps: vec![m.fps as f32],
                        });
                    }
                }
            }
        }
        cams.push(Camera {
            backend: "openni2",
            uri: info.uri,
            name: format!("{} {}", info.vendor, info.name),
            modes,
        });
    }
    Ok(cams)
}
