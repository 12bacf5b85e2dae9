//! The learned codec's codeword grid, entropy-coded (`ColorPayload.data`
//! format version 2; version 1 is the plain bit-packing in
//! `semlink_proto::codewords`, still read).
//!
//! Each index is coded with the LZMA-style adaptive binary range coder the
//! depth codec uses, in raster order, as a series of yes/no questions "is it
//! this code?", each under its own adaptive context, the first yes naming it:
//! the same index as the previous frame's at this cell moved by the frame's
//! global shift (temporal frames only: the encoder picks the shift, within
//! ±[`MAX_SHIFT`] cells, that repeats most codes — a turning camera moves the
//! whole grid; context: whether the cells to the left and above were, and
//! whether the reference cell was in the frame before), the same as the left
//! neighbour's (context: whether left and up agree), the same as the upper
//! neighbour's, then (temporal frames with flag bit 2) one of the
//! last 8 codes that replaced the reference code at any cell,
//! latest first — a code at the edge of two flips between the same few — or
//! else the index itself through a bit tree of `2^bits` adaptive nodes. A
//! code already asked about is not asked again, by both ends. A 30 fps
//! stream repeats most of its codes from frame to frame, which the temporal
//! frames turn into a fraction of a bit per cell; like H.264's P frames they
//! decode only on top of the frame before them.
//!
//! A stream's temporal grids go on with the adaptive contexts the frame before
//! ended with (flag bit 1), so that a frame of few literals, which rate-aware
//! code choice ([`super::codeword_choice`]) makes common, does not pay to
//! relearn them.
//!
//! Layout: byte 0 version ([`RC_FORMAT_VERSION`]), 1 bits per index, 2..4 grid
//! width (u16 LE), 4..6 height, 6 flags (bit 0: temporal, bit 1: contexts
//! carried, bit 2: successors asked), 7 and 8 the shift
//! in cells (x, y; i8), then the range coder's bytes.

use semlink_proto::codewords::{CodewordGrid, MAX_BITS};

use super::codeword_choice::RateChoice;
use crate::range_coder::{Decoder, Encoder};

/// The format version byte of an entropy-coded grid.
pub const RC_FORMAT_VERSION: u8 = 2;
/// Header bytes before the range coder's.
pub const RC_HEADER_BYTES: usize = 9;
const FLAG_TEMPORAL: u8 = 1;
/// The contexts go on from the reference frame's (temporal grids only).
const FLAG_CARRIED: u8 = 2;
/// A changed cell is asked about the codes that last replaced its reference
/// code (temporal grids only; grids without it decode as before it was added).
const FLAG_SUCCESSORS: u8 = 4;
/// The largest global shift, in cells, a temporal grid names.
pub const MAX_SHIFT: i8 = 4;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodewordRcError {
    #[error("entropy-coded grid of {0} bytes is shorter than its {RC_HEADER_BYTES}-byte header")]
    NoHeader(usize),
    #[error("grid format version {0}, expected {RC_FORMAT_VERSION}")]
    Version(u8),
    #[error("grid is {found:?} (width, height, bits), the model's is {expected:?}")]
    Shape {
        found: (u16, u16, u8),
        expected: (u16, u16, u8),
    },
    #[error("a temporal grid needs the previous frame's grid, which was not decoded")]
    ReferenceLost,
    #[error("this grid goes on from the previous frame's coding contexts, which this decoder does not have (decode the run in order)")]
    ContextsLost,
    #[error("entropy-coded grid truncated: the range coder ran past its {0} bytes")]
    Truncated(usize),
    #[error("unknown grid flags {0:#04x}")]
    Flags(u8),
    #[error("grid shift ({0}, {1}) beyond ±{MAX_SHIFT} cells")]
    Shift(i8, i8),
}

/// The shift (x, y) within ±[`MAX_SHIFT`] at which `previous` repeats most of
/// `grid`'s codes (ties: the smallest shift).
fn best_shift(grid: &CodewordGrid, previous: &CodewordGrid) -> (i8, i8) {
    let (w, h) = (
        usize::from(grid.width) as i64,
        usize::from(grid.height) as i64,
    );
    let mut best = ((0i8, 0i8), 0usize);
    for dy in -MAX_SHIFT..=MAX_SHIFT {
        for dx in -MAX_SHIFT..=MAX_SHIFT {
            let mut same = 0;
            for y in 0.max(-i64::from(dy))..h.min(h - i64::from(dy)) {
                for x in 0.max(-i64::from(dx))..w.min(w - i64::from(dx)) {
                    let (sx, sy) = (x + i64::from(dx), y + i64::from(dy));
                    if grid.indices[(y * w + x) as usize]
                        == previous.indices[(sy * w + sx) as usize]
                    {
                        same += 1;
                    }
                }
            }
            let closer = |a: (i8, i8), b: (i8, i8)| a.0.abs() + a.1.abs() < b.0.abs() + b.1.abs();
            if same > best.1 || (same == best.1 && closer((dx, dy), best.0)) {
                best = ((dx, dy), same);
            }
        }
    }
    best.0
}

/// Whether an entropy-coded grid is temporal (`None`: not this format).
pub fn is_temporal(data: &[u8]) -> Option<bool> {
    (data.len() >= RC_HEADER_BYTES && data[0] == RC_FORMAT_VERSION)
        .then(|| data[6] & FLAG_TEMPORAL != 0)
}

/// Codes `grid`, against `previous` (the frame before, same shape) when given.
pub fn encode(grid: &CodewordGrid, previous: Option<&CodewordGrid>) -> Vec<u8> {
    let (data, sent, _) = encode_with(grid, previous.map(|p| (p, None)), None);
    debug_assert_eq!(&sent, grid);
    data
}

/// Codes `nearest` against `previous` (the reference and, to carry, the
/// contexts it ended with), moving cells to cheaper codes where `choice`
/// allows; the bytes, the grid they decode to (the next frame's reference)
/// and the contexts they end with.
pub(crate) fn encode_with(
    nearest: &CodewordGrid,
    previous: Option<(&CodewordGrid, Option<&Model>)>,
    choice: Option<&RateChoice<'_>>,
) -> (Vec<u8>, CodewordGrid, Model) {
    let grid = nearest;
    let previous = previous
        .filter(|(p, _)| (p.width, p.height, p.bits) == (grid.width, grid.height, grid.bits));
    // Only a temporal grid carries contexts (there is none without a reference).
    let carried = previous
        .and_then(|(_, m)| m)
        .filter(|m| m.tree.len() == 1usize << grid.bits);
    let previous = previous.map(|(p, _)| p);
    let shift = previous.map_or((0, 0), |p| best_shift(grid, p));
    let mut out = vec![RC_FORMAT_VERSION, grid.bits];
    out.extend(grid.width.to_le_bytes());
    out.extend(grid.height.to_le_bytes());
    out.push(match (previous.is_some(), carried.is_some()) {
        (true, true) => FLAG_TEMPORAL | FLAG_SUCCESSORS | FLAG_CARRIED,
        (true, false) => FLAG_TEMPORAL | FLAG_SUCCESSORS,
        (false, _) => 0,
    });
    out.extend([shift.0 as u8, shift.1 as u8]);
    let mut enc = Encoder::new(out);
    let mut model = carried.cloned().unwrap_or_else(|| Model::new(grid.bits));
    let (w, h, bits) = (usize::from(grid.width), usize::from(grid.height), grid.bits);
    let mut decided = Vec::with_capacity(w * h);
    // The encoder knows each cell's value; `code_cells` asks about it cell by cell.
    let value = &grid.indices;
    code_cells(
        w,
        h,
        previous.map(|p| Reference {
            indices: &p.indices,
            shift,
            successors: true,
        }),
        &mut model,
        &mut decided,
        |model, questions, cell| {
            let (yes, v) = match choice {
                Some(c) => c.choose(cell, value[cell], questions, model, bits),
                None => (
                    questions.iter().position(|q| q.1 == value[cell]),
                    value[cell],
                ),
            };
            for (j, &(context, code)) in questions.iter().enumerate() {
                enc.bit(model.bit(context), yes == Some(j));
                if yes == Some(j) {
                    return (code, yes);
                }
            }
            let mut node = 1usize;
            for b in (0..bits).rev() {
                let bit = (v >> b) & 1 == 1;
                enc.bit(&mut model.tree[node], bit);
                node = node * 2 + usize::from(bit);
            }
            (v, None)
        },
    );
    let sent = CodewordGrid {
        indices: decided,
        ..grid.clone()
    };
    (enc.finish(), sent, model)
}

/// Decodes a grid of the model's `expected` shape (width, height, bits); a
/// temporal one needs `previous`. Total: any bytes give a grid or an error,
/// and nothing beyond the expected shape is allocated.
pub fn decode(
    data: &[u8],
    expected: (u16, u16, u8),
    previous: Option<&CodewordGrid>,
) -> Result<CodewordGrid, CodewordRcError> {
    decode_with(data, expected, previous.map(|p| (p, None))).map(|(grid, _)| grid)
}

/// [`decode`], with the contexts the reference ended with for a grid that
/// carries them; also gives the contexts this one ends with.
fn decode_with(
    data: &[u8],
    expected: (u16, u16, u8),
    previous: Option<(&CodewordGrid, Option<&Model>)>,
) -> Result<(CodewordGrid, Model), CodewordRcError> {
    if data.len() < RC_HEADER_BYTES {
        return Err(CodewordRcError::NoHeader(data.len()));
    }
    if data[0] != RC_FORMAT_VERSION {
        return Err(CodewordRcError::Version(data[0]));
    }
    let found = (
        u16::from_le_bytes([data[2], data[3]]),
        u16::from_le_bytes([data[4], data[5]]),
        data[1],
    );
    if found != expected || !(1..=MAX_BITS).contains(&found.2) || found.0 == 0 || found.1 == 0 {
        return Err(CodewordRcError::Shape { found, expected });
    }
    let flags = data[6];
    let carries = flags & FLAG_CARRIED != 0;
    let temporal_only = FLAG_CARRIED | FLAG_SUCCESSORS;
    if flags & !(FLAG_TEMPORAL | temporal_only) != 0
        || (flags & temporal_only != 0 && flags & FLAG_TEMPORAL == 0)
    {
        return Err(CodewordRcError::Flags(flags));
    }
    let shift = (data[7] as i8, data[8] as i8);
    // unsigned_abs: a hostile -128 has no i8 absolute value.
    let limit = MAX_SHIFT.unsigned_abs();
    if shift.0.unsigned_abs() > limit || shift.1.unsigned_abs() > limit {
        return Err(CodewordRcError::Shift(shift.0, shift.1));
    }
    let (w, h, bits) = (usize::from(found.0), usize::from(found.1), found.2);
    let previous = previous.filter(|(p, _)| (p.width, p.height, p.bits) == expected);
    let mut model = Model::new(bits);
    if carries {
        // A tree of another size would be read out of bounds: not this stream's.
        let m = previous
            .and_then(|(_, m)| m)
            .filter(|m| m.tree.len() == 1usize << bits)
            .ok_or(CodewordRcError::ContextsLost)?;
        model = m.clone();
    }
    let previous = if flags & FLAG_TEMPORAL != 0 {
        let (p, _) = previous.ok_or(CodewordRcError::ReferenceLost)?;
        Some(Reference {
            indices: &p.indices,
            shift,
            successors: flags & FLAG_SUCCESSORS != 0,
        })
    } else {
        None
    };
    let body = &data[RC_HEADER_BYTES..];
    let mut dec = Decoder::new(body);
    let mut indices = Vec::with_capacity(w * h);
    code_cells(
        w,
        h,
        previous,
        &mut model,
        &mut indices,
        |model, questions, _| {
            for (j, &(context, code)) in questions.iter().enumerate() {
                if dec.bit(model.bit(context)) {
                    return (code, Some(j));
                }
            }
            let mut node = 1usize;
            for _ in 0..bits {
                let bit = dec.bit(&mut model.tree[node]);
                node = node * 2 + usize::from(bit);
            }
            ((node - (1usize << bits)) as u16, None)
        },
    );
    if dec.overrun() {
        return Err(CodewordRcError::Truncated(body.len()));
    }
    let grid = CodewordGrid {
        width: found.0,
        height: found.1,
        bits,
        indices,
    };
    Ok((grid, model))
}

mod cells;
mod stream;

use cells::{code_cells, Reference};
pub(crate) use cells::{Model, Questions};
pub use stream::{GridStreamDecoder, GridStreamEncoder, GridStreamError};

#[cfg(test)]
mod tests;
