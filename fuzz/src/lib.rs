//! Fuzz targets for what semlink decodes from the network: depth payloads,
//! the learned codec's codeword grid, JPEG and H.264 colour, and whole uplink messages
//! (protobuf, header checks, and every payload they carry).
//!
//! Each target takes any bytes and must return: no panic, no endless loop, no
//! allocation beyond the frame size the input declares. `src/bin/fuzz_*.rs` run
//! them under AFL++ (`scripts/fuzz`); `tests/replay.rs` runs the committed
//! corpus and the regression cases through them in the ordinary test suite.

use prost::Message;
use semlink_proto::codewords::CodewordGrid;
use semlink_proto::pb::{self, uplink_message};
use semlink_rgbd::color::MAX_PIXELS;
use semlink_rgbd::color::{codeword_rc, decode_jpeg, H264Decoder};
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
    ("h264", h264),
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

/// Cells of an entropy-coded grid the codewords target decodes, at most.
pub const MAX_FUZZ_CELLS: u32 = 4096;

pub fn codewords(data: &[u8]) {
    if let Ok(grid) = CodewordGrid::unpack(data) {
        let again = CodewordGrid::unpack(&grid.pack()).expect("a packed grid unpacks");
        assert_eq!(again, grid);
    }
    // The entropy-coded format, at the shape its header claims (when small),
    // on its own and against a reference grid.
    if let [_, bits, w0, w1, h0, h1, ..] = *data {
        let (w, h) = (u16::from_le_bytes([w0, w1]), u16::from_le_bytes([h0, h1]));
        if u32::from(w) * u32::from(h) > MAX_FUZZ_CELLS {
            return;
        }
        let cells = usize::from(w) * usize::from(h);
        let reference = CodewordGrid::new(w, h, bits, vec![0; cells]).ok();
        for previous in [None, reference.as_ref()] {
            if let Ok(g) = codeword_rc::decode(data, (w, h, bits), previous) {
                assert!(g.validate().is_ok());
                let again =
                    codeword_rc::decode(&codeword_rc::encode(&g, previous), (w, h, bits), previous);
                assert_eq!(again.as_ref(), Ok(&g));
            }
        }
        // In a stream, after a real frame: a grid that carries that frame's
        // coding contexts is read with them.
        if let Some(first) = reference {
            let mut encoder = codeword_rc::GridStreamEncoder::new(0);
            let mut stream = codeword_rc::GridStreamDecoder::default();
            let intra = encoder.encode(first.clone());
            if stream.decode(&intra, (w, h, bits), 1).is_ok() {
                if let Ok(g) = stream.decode(data, (w, h, bits), 2) {
                    assert!(g.validate().is_ok());
                }
            }
        }
    }
}

/// An H.264-target input: the session's size and its access units, in order.
pub type H264Input<'a> = ((u32, u32), Vec<&'a [u8]>);

/// Splits an H.264-target input: the session's size in 16-pixel units (folded
/// into 1..=64, i.e. up to 1024), then access units, each prefixed by its
/// length (u16 LE), decoded as consecutive frames.
pub fn h264_input(data: &[u8]) -> Option<H264Input<'_>> {
    let [w, h, rest @ ..] = data else {
        return None;
    };
    let mut rest: &[u8] = rest;
    let side = |v: u8| (u32::from(v) % 64 + 1) * 16;
    let mut units = Vec::new();
    while let [a, b, tail @ ..] = rest {
        let n = usize::from(u16::from_le_bytes([*a, *b])).min(tail.len());
        units.push(&tail[..n]);
        rest = &tail[n..];
    }
    Some(((side(*w), side(*h)), units))
}

/// The inverse of [`h264_input`], for seeds (sizes in 16-pixel units).
pub fn h264_seed(w16: u8, h16: u8, units: &[Vec<u8>]) -> Vec<u8> {
    let mut out = vec![w16.saturating_sub(1), h16.saturating_sub(1)];
    for u in units {
        let n = u.len().min(usize::from(u16::MAX));
        out.extend((n as u16).to_le_bytes());
        out.extend(&u[..n]);
    }
    out
}

pub fn h264(data: &[u8]) {
    if let Some(((w, h), units)) = h264_input(data) {
        decode_h264(w, h, &units);
    }
}

/// Access units decode, in order, to the session's size or are errors.
fn decode_h264(w: u32, h: u32, units: &[&[u8]]) {
    let Ok(mut decoder) = H264Decoder::new(w, h) else {
        return;
    };
    for (i, unit) in units.iter().enumerate() {
        if let Ok(img) = decoder.decode(unit, i as u64 + 1) {
            assert_eq!(img.dimensions(), (w, h));
        }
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
            Ok(pb::ColorCodec::H264) => {
                let (w, h) = frame
                    .header
                    .as_ref()
                    .map_or((0, 0), |h| (h.width, h.height));
                if w <= MAX_FUZZ_SIDE && h <= MAX_FUZZ_SIDE {
                    decode_h264(w, h, &[&c.data]);
                }
            }
            _ => {}
        }
    }
}
