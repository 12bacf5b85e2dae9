//! The learned codec's codeword grid, entropy-coded (`ColorPayload.data`
//! format version 2; version 1 is the plain bit-packing in
//! `semlink_proto::codewords`, still read).
//!
//! Each index is coded with the LZMA-style adaptive binary range coder the
//! depth codec uses, in raster order, as the first of these that holds:
//! the same index as the previous frame's at this cell moved by the frame's
//! global shift (temporal frames only: the encoder picks the shift, within
//! ±[`MAX_SHIFT`] cells, that repeats most codes — a turning camera moves the
//! whole grid; context: whether the cells to the left and above were), the same as the left
//! neighbour's (context: whether left and up agree), the same as the upper
//! neighbour's, or else the index itself through a bit tree of `2^bits`
//! adaptive nodes. A candidate already ruled out (equal to one that was
//! refused) is skipped by both ends. A 30 fps stream repeats most of its
//! codes from frame to frame, which the temporal frames turn into a fraction
//! of a bit per cell; like H.264's P frames they decode only on top of the
//! frame before them.
//!
//! A stream's temporal grids go on with the adaptive contexts the frame before
//! ended with (flag bit 1), so that a frame of few literals, which rate-aware
//! code choice ([`super::codeword_choice`]) makes common, does not pay to
//! relearn them.
//!
//! Layout: byte 0 version ([`RC_FORMAT_VERSION`]), 1 bits per index, 2..4 grid
//! width (u16 LE), 4..6 height, 6 flags (bit 0: temporal, bit 1: contexts
//! carried), 7 and 8 the shift
//! in cells (x, y; i8), then the range coder's bytes.

use semlink_proto::codewords::{CodewordGrid, MAX_BITS};

use super::codeword_choice::RateChoice;
use crate::range_coder::{Bit, Decoder, Encoder};

/// The format version byte of an entropy-coded grid.
pub const RC_FORMAT_VERSION: u8 = 2;
/// Header bytes before the range coder's.
pub const RC_HEADER_BYTES: usize = 9;
const FLAG_TEMPORAL: u8 = 1;
/// The contexts go on from the reference frame's (temporal grids only).
const FLAG_CARRIED: u8 = 2;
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

/// The contexts: fresh for an intra grid; a temporal grid flagged
/// [`FLAG_CARRIED`] goes on from those its reference frame ended with (a
/// run's grids decode in order anyway), so a sparse frame of few literals
/// does not relearn the literal tree from nothing.
#[derive(Clone)]
pub(crate) struct Model {
    /// Context: the outcome at the reference cell in the frame before (carried
    /// contexts only: a still region stays still), at the cell to the left
    /// and at the cell above.
    same_as_previous: [Bit; 27],
    same_as_left: [Bit; 2],
    same_as_up: Bit,
    tree: Vec<Bit>,
    /// This frame's temporal outcome per cell, the next one's context.
    outcomes: Vec<u8>,
}

impl Model {
    fn new(bits: u8) -> Self {
        Self {
            same_as_previous: [Bit::default(); 27],
            same_as_left: [Bit::default(); 2],
            same_as_up: Bit::default(),
            tree: vec![Bit::default(); 1usize << bits],
            outcomes: Vec::new(),
        }
    }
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

/// One cell's coding decisions, shared by both ends so that they stay mirror
/// images: `choose` answers "is the value this candidate?".
/// The previous frame's grid and the shift (x, y) its cells are read at.
type Reference<'a> = (&'a [u16], (i8, i8));

/// Outcome of a cell's temporal flag, the context of its neighbours' flags.
const NO_FLAG: u8 = 0;
const REPEATED: u8 = 1;
const CHANGED: u8 = 2;

fn code_cells(
    width: usize,
    height: usize,
    previous: Option<Reference<'_>>,
    model: &mut Model,
    out: &mut Vec<u16>,
    mut flag: impl FnMut(&mut Bit, &[Bit], u16, usize) -> bool,
    mut literal: impl FnMut(&mut [Bit], usize) -> u16,
) {
    let mut outcomes = vec![NO_FLAG; width];
    // The frame before's outcomes (empty when the contexts are fresh).
    let before = std::mem::take(&mut model.outcomes);
    let mut now = vec![NO_FLAG; width * height];
    for y in 0..height {
        let mut left_outcome = NO_FLAG;
        for (x, above) in outcomes.iter_mut().enumerate() {
            let i = y * width + x;
            let left = (x > 0).then(|| out[i - 1]);
            let up = (y > 0).then(|| out[i - width]);
            let mut refused: [Option<u16>; 2] = [None; 2];
            let source = previous.and_then(|(_, (dx, dy))| {
                let (sx, sy) = (x as i64 + i64::from(dx), y as i64 + i64::from(dy));
                ((0..width as i64).contains(&sx) && (0..height as i64).contains(&sy))
                    .then(|| sy as usize * width + sx as usize)
            });
            let reference = previous.zip(source).map(|((prev, _), j)| prev[j]);
            let up_outcome = std::mem::replace(above, NO_FLAG);
            if let Some(p) = reference {
                let was = source
                    .and_then(|j| before.get(j))
                    .copied()
                    .unwrap_or(NO_FLAG);
                let ctx =
                    usize::from(was) * 9 + usize::from(left_outcome) * 3 + usize::from(up_outcome);
                let same = flag(&mut model.same_as_previous[ctx], &model.tree, p, i);
                *above = if same { REPEATED } else { CHANGED };
                left_outcome = *above;
                now[i] = *above;
                if same {
                    out.push(p);
                    continue;
                }
                refused[0] = Some(p);
            } else {
                left_outcome = NO_FLAG;
            }
            if let Some(l) = left.filter(|l| refused[0] != Some(*l)) {
                let ctx = usize::from(up == Some(l));
                if flag(&mut model.same_as_left[ctx], &model.tree, l, i) {
                    out.push(l);
                    continue;
                }
                refused[1] = Some(l);
            }
            if let Some(u) = up.filter(|u| !refused.contains(&Some(*u))) {
                if flag(&mut model.same_as_up, &model.tree, u, i) {
                    out.push(u);
                    continue;
                }
            }
            out.push(literal(&mut model.tree, i));
        }
    }
    model.outcomes = now;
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
        (true, true) => FLAG_TEMPORAL | FLAG_CARRIED,
        (true, false) => FLAG_TEMPORAL,
        (false, _) => 0,
    });
    out.extend([shift.0 as u8, shift.1 as u8]);
    let enc = std::cell::RefCell::new(Encoder::new(out));
    let mut model = carried.cloned().unwrap_or_else(|| Model::new(grid.bits));
    let (w, h, bits) = (usize::from(grid.width), usize::from(grid.height), grid.bits);
    let mut decided = Vec::with_capacity(w * h);
    // The encoder knows each cell's value; `code_cells` asks about it cell by cell.
    let value = &grid.indices;
    code_cells(
        w,
        h,
        previous.map(|p| (p.indices.as_slice(), shift)),
        &mut model,
        &mut decided,
        |p, tree, candidate, cell| {
            let same = match choice {
                Some(c) => c.accepts(cell, value[cell], candidate, *p, tree, bits),
                None => candidate == value[cell],
            };
            enc.borrow_mut().bit(p, same);
            same
        },
        |tree, cell| {
            let v = match choice {
                Some(c) => c.cheapest_literal(cell, value[cell], tree, bits),
                None => value[cell],
            };
            let mut node = 1usize;
            for b in (0..bits).rev() {
                let bit = (v >> b) & 1 == 1;
                enc.borrow_mut().bit(&mut tree[node], bit);
                node = node * 2 + usize::from(bit);
            }
            v
        },
    );
    let sent = CodewordGrid {
        indices: decided,
        ..grid.clone()
    };
    (enc.into_inner().finish(), sent, model)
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
    if flags & !(FLAG_TEMPORAL | FLAG_CARRIED) != 0 || (carries && flags & FLAG_TEMPORAL == 0) {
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
        Some((p.indices.as_slice(), shift))
    } else {
        None
    };
    let body = &data[RC_HEADER_BYTES..];
    let dec = std::cell::RefCell::new(Decoder::new(body));
    let mut indices = Vec::with_capacity(w * h);
    code_cells(
        w,
        h,
        previous,
        &mut model,
        &mut indices,
        |p, _, _, _| dec.borrow_mut().bit(p),
        |tree, _| {
            let mut node = 1usize;
            for _ in 0..bits {
                let bit = dec.borrow_mut().bit(&mut tree[node]);
                node = node * 2 + usize::from(bit);
            }
            (node - (1usize << bits)) as u16
        },
    );
    if dec.borrow().overrun() {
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

mod stream;
pub use stream::{GridStreamDecoder, GridStreamEncoder, GridStreamError};

#[cfg(test)]
mod tests;
