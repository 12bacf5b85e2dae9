//! Fuzz targets for what semlink decodes from the network: depth payloads,
//! the learned codec's codeword grid, JPEG colour, and whole uplink messages
//! (protobuf, header checks, and every payload they carry).
//!
//! Each target takes any bytes and must return: no panic, no endless loop, no
//! allocation beyond the frame size the input declares. `src/bin/fuzz_*.rs` run
//! them under AFL++ (`scripts/fuzz`); `tests/replay.rs` runs the committed
//! corpus and the regression cases through them in the ordinary test suite.

use prost::Message;
use semlink_proto::codewords::CodewordGrid;
use semlink_proto::pb::{self, uplink_message};
use semlink_rgbd::color::decode_jpeg;
use semlink_rgbd::color::MAX_PIXELS;
use semlink_rgbd::depth::DepthCodecKind;

/// Frame sides the depth target declares, at most: large enough for every
/// code path, small enough that AFL's inputs run in microseconds.
pub const MAX_FUZZ_SIDE: u32 = 1024;

/// A fuzz target: any bytes in, returns or panics.
pub type Target = fn(&[u8]);

/// The targets by name, as `scripts/fuzz` and the replay test know them.
pub const TARGETS: &[(&str, Target)] = &[
    ("depth", depth),
    ("codewords", codewords),
    ("jpeg", jpeg),
    ("uplink", uplink),
];

/// Splits a depth-target input: codec id, width and height (u16 LE, folded
/// into `0..=MAX_FUZZ_SIDE`), then the payload.
pub fn depth_input(data: &[u8]) -> Option<pb::DepthPayload> {
    let [codec, w0, w1, h0, h1, payload @ ..] = data else {
        return None;
    };
    let side = |a: u8, b: u8| u32::from(u16::from_le_bytes([a, b])) % (MAX_FUZZ_SIDE + 1);
    Some(pb::DepthPayload {
        // 0 and 5 are not codecs: the unknown-codec path is fuzzed too.
        codec: i32::from(*codec % 6),
        width: side(*w0, *w1),
        height: side(*h0, *h1),
        data: payload.to_vec(),
    })
}

/// The inverse of [`depth_input`], for seeds.
pub fn depth_seed(payload: &pb::DepthPayload) -> Vec<u8> {
    let mut out = vec![payload.codec as u8];
    out.extend((payload.width as u16).to_le_bytes());
    out.extend((payload.height as u16).to_le_bytes());
    out.extend(&payload.data);
    out
}

pub fn depth(data: &[u8]) {
    if let Some(payload) = depth_input(data) {
        decode_depth(&payload);
    }
}

/// A depth payload decodes to the size it declares, or is an error.
fn decode_depth(payload: &pb::DepthPayload) {
    if let Ok(img) = DepthCodecKind::decode(payload) {
        assert_eq!(img.dimensions(), (payload.width, payload.height));
    }
}

pub fn codewords(data: &[u8]) {
    if let Ok(grid) = CodewordGrid::unpack(data) {
        let again = CodewordGrid::unpack(&grid.pack()).expect("a packed grid unpacks");
        assert_eq!(again, grid);
    }
}

pub fn jpeg(data: &[u8]) {
    if let Ok(img) = decode_jpeg(data) {
        assert!(u64::from(img.width()) * u64::from(img.height()) <= MAX_PIXELS);
    }
}

/// What the cloud does with an uplink message before its own pipeline: the
/// protobuf, the header's checks, the depth payload, a JPEG or codeword colour
/// payload.
pub fn uplink(data: &[u8]) {
    let Ok(msg) = pb::UplinkMessage::decode(data) else {
        return;
    };
    let Some(uplink_message::Msg::Frame(frame)) = msg.msg else {
        return;
    };
    if let Some(header) = &frame.header {
        let _ = header.checked_intrinsics();
    }
    if let Some(d) = frame.depth.as_ref() {
        if d.width <= MAX_FUZZ_SIDE && d.height <= MAX_FUZZ_SIDE {
            decode_depth(d);
        }
    }
    if let Some(c) = &frame.color {
        match pb::ColorCodec::try_from(c.codec) {
            Ok(pb::ColorCodec::Jpeg) => jpeg(&c.data),
            Ok(pb::ColorCodec::LearnedVq) => codewords(&c.data),
            _ => {}
        }
    }
}
