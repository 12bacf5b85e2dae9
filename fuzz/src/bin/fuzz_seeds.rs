//! Writes a seed corpus for every fuzz target from real frames: small crops of a
//! recorded dump's colour and depth, encoded with every codec, and whole uplink
//! messages built from them. Small on purpose: AFL++ mutates short inputs fastest.
//!
//!     fuzz-seeds --dump tests/fixtures/tum_fr1_rpy_5 --out fuzz/corpus

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Parser;
use image::imageops;
use prost::Message;
use semlink_fuzz::{depth_seed, h264_seed};
use semlink_proto::codewords::CodewordGrid;
use semlink_proto::pb::{self, uplink_message};
use semlink_proto::Intrinsics;
use semlink_rgbd::color::{ColorCodec, H264Codec, H264Settings, JpegCodec};
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::tum::TumDump;
use semlink_rgbd::DepthImage;

#[derive(Parser)]
struct Args {
    /// A TUM-layout dump to take frames from.
    #[arg(long)]
    dump: PathBuf,
    /// Seeds go to OUT/<target>/.
    #[arg(long)]
    out: PathBuf,
    /// Frames of the dump to use.
    #[arg(long, default_value_t = 2)]
    frames: usize,
}

const DEPTH_CODECS: [DepthCodecKind; 4] = [
    DepthCodecKind::Raw,
    DepthCodecKind::Png,
    DepthCodecKind::RvlZstd { level: 1 },
    DepthCodecKind::PaletteRc,
];

fn write(out: &Path, target: &str, name: &str, bytes: &[u8]) -> Result<()> {
    let dir = out.join(target);
    std::fs::create_dir_all(&dir).with_context(|| dir.display().to_string())?;
    let path = dir.join(name);
    std::fs::write(&path, bytes).with_context(|| path.display().to_string())
}

fn crop_depth(d: &DepthImage, x: u32, y: u32, w: u32, h: u32) -> DepthImage {
    imageops::crop_imm(d, x, y, w, h).to_image()
}

fn main() -> Result<()> {
    let args = Args::parse();
    let dump = TumDump::open(&args.dump).with_context(|| args.dump.display().to_string())?;
    let mut jpeg = JpegCodec::new(50)?;
    for i in 0..dump.len().min(args.frames) {
        let f = dump.load(i)?;
        let (w, h) = f.rgb.dimensions();
        for (j, (cw, ch)) in [(32u32, 24u32), (64, 48)].into_iter().enumerate() {
            let (x, y) = ((w - cw) / 2, (h - ch) / 2);
            let depth = crop_depth(&f.depth, x, y, cw, ch);
            for kind in DEPTH_CODECS {
                let payload = kind.encode(&depth)?;
                let name = format!("f{i}-{j}-{}", kind.name());
                write(&args.out, "depth", &name, &depth_seed(&payload))?;
            }
            let rgb = imageops::crop_imm(&f.rgb, x, y, cw, ch).to_image();
            let color = jpeg.encode(&rgb)?;
            write(&args.out, "jpeg", &format!("f{i}-{j}-q50.jpg"), &color.data)?;
            // A keyframe and the P frames after it, of the crop panning by a pixel.
            let mut h264 = H264Codec::new(H264Settings {
                qp: 30,
                keyframe_interval: 30,
            })?;
            let units = (0..3)
                .map(|k| {
                    let moved = imageops::crop_imm(&f.rgb, x + k, y, cw, ch).to_image();
                    h264.encode(&moved).map(|p| p.data)
                })
                .collect::<Result<Vec<_>, _>>()?;
            let seed = h264_seed((cw / 16) as u8, (ch / 16) as u8, &units);
            write(&args.out, "h264", &format!("f{i}-{j}-qp30"), &seed)?;

            // A whole frame as the edge sends it: JPEG colour, palette-rc depth.
            let frame = pb::Frame {
                header: Some(pb::FrameHeader {
                    sequence: i as u64 + 1,
                    rgb_stamp_ns: f.rgb_stamp_ns,
                    depth_stamp_ns: f.depth_stamp_ns,
                    intrinsics: Some(pb::CameraIntrinsics::from(&Intrinsics::tum_freiburg1())),
                    color_codec: pb::ColorCodec::Jpeg as i32,
                    width: cw,
                    height: ch,
                    ..Default::default()
                }),
                color: Some(color),
                depth: Some(DepthCodecKind::PaletteRc.encode(&depth)?),
            };
            let msg = pb::UplinkMessage {
                msg: Some(uplink_message::Msg::Frame(frame)),
            };
            write(
                &args.out,
                "uplink",
                &format!("f{i}-{j}-frame"),
                &msg.encode_to_vec(),
            )?;
        }
    }
    let hello = pb::UplinkMessage {
        msg: Some(uplink_message::Msg::Hello(pb::SessionHello {
            robot_id: "robot".into(),
            run_id: 1,
            color_codec: pb::ColorCodec::Jpeg as i32,
            depth_codec: pb::DepthCodec::PaletteRc as i32,
            width: 640,
            height: 480,
            ..Default::default()
        })),
    };
    write(&args.out, "uplink", "hello", &hello.encode_to_vec())?;

    // Codeword grids of the learned codec's shapes, with patterned indices.
    for (w, h, bits) in [
        (40u16, 30u16, 8u8),
        (8, 6, 3),
        (5, 4, 10),
        (3, 2, 16),
        (1, 1, 1),
    ] {
        let n = usize::from(w) * usize::from(h);
        let mask = (1u32 << bits) - 1;
        let indices = (0..n)
            .map(|k| ((k as u32).wrapping_mul(2_654_435_761) & mask) as u16)
            .collect();
        let grid = CodewordGrid::new(w, h, bits, indices)?;
        write(
            &args.out,
            "codewords",
            &format!("{w}x{h}x{bits}"),
            &grid.pack(),
        )?;
        // Entropy-coded, alone and against a reference of zeros (what the target uses).
        let zeros = CodewordGrid::new(w, h, bits, vec![0; n])?;
        for (name, previous) in [("rc", None), ("rc-temporal", Some(&zeros))] {
            let data = semlink_rgbd::color::codeword_rc::encode(&grid, previous);
            write(
                &args.out,
                "codewords",
                &format!("{w}x{h}x{bits}-{name}"),
                &data,
            )?;
        }
    }
    println!("seeds written to {}", args.out.display());
    Ok(())
}
