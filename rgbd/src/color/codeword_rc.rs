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
//! Layout: byte 0 version ([`RC_FORMAT_VERSION`]), 1 bits per index, 2..4 grid
//! width (u16 LE), 4..6 height, 6 flags (bit 0: temporal), 7 and 8 the shift
//! in cells (x, y; i8), then the range coder's bytes.

use semlink_proto::codewords::{CodewordGrid, MAX_BITS};

use crate::range_coder::{Bit, Decoder, Encoder};

/// The format version byte of an entropy-coded grid.
pub const RC_FORMAT_VERSION: u8 = 2;
/// Header bytes before the range coder's.
pub const RC_HEADER_BYTES: usize = 9;
const FLAG_TEMPORAL: u8 = 1;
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
    #[error("entropy-coded grid truncated: the range coder ran past its {0} bytes")]
    Truncated(usize),
    #[error("unknown grid flags {0:#04x}")]
    Flags(u8),
    #[error("grid shift ({0}, {1}) beyond ±{MAX_SHIFT} cells")]
    Shift(i8, i8),
}

/// The contexts, fresh for every frame (so a frame decodes from its bytes and
/// its reference alone).
struct Model {
    /// Context: the outcome at the cell to the left and at the cell above.
    same_as_previous: [Bit; 9],
    same_as_left: [Bit; 2],
    same_as_up: Bit,
    tree: Vec<Bit>,
}

impl Model {
    fn new(bits: u8) -> Self {
        Self {
            same_as_previous: [Bit::default(); 9],
            same_as_left: [Bit::default(); 2],
            same_as_up: Bit::default(),
            tree: vec![Bit::default(); 1usize << bits],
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
    mut flag: impl FnMut(&mut Bit, u16, usize) -> bool,
    mut literal: impl FnMut(&mut [Bit], usize) -> u16,
) {
    let mut outcomes = vec![NO_FLAG; width];
    for y in 0..height {
        let mut left_outcome = NO_FLAG;
        for (x, above) in outcomes.iter_mut().enumerate() {
            let i = y * width + x;
            let left = (x > 0).then(|| out[i - 1]);
            let up = (y > 0).then(|| out[i - width]);
            let mut refused: [Option<u16>; 2] = [None; 2];
            let reference = previous.and_then(|(prev, (dx, dy))| {
                let (sx, sy) = (x as i64 + i64::from(dx), y as i64 + i64::from(dy));
                ((0..width as i64).contains(&sx) && (0..height as i64).contains(&sy))
                    .then(|| prev[sy as usize * width + sx as usize])
            });
            let up_outcome = std::mem::replace(above, NO_FLAG);
            if let Some(p) = reference {
                let ctx = usize::from(left_outcome) * 3 + usize::from(up_outcome);
                let same = flag(&mut model.same_as_previous[ctx], p, i);
                *above = if same { REPEATED } else { CHANGED };
                left_outcome = *above;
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
                if flag(&mut model.same_as_left[ctx], l, i) {
                    out.push(l);
                    continue;
                }
                refused[1] = Some(l);
            }
            if let Some(u) = up.filter(|u| !refused.contains(&Some(*u))) {
                if flag(&mut model.same_as_up, u, i) {
                    out.push(u);
                    continue;
                }
            }
            out.push(literal(&mut model.tree, i));
        }
    }
}

/// Codes `grid`, against `previous` (the frame before, same shape) when given.
pub fn encode(grid: &CodewordGrid, previous: Option<&CodewordGrid>) -> Vec<u8> {
    let previous =
        previous.filter(|p| (p.width, p.height, p.bits) == (grid.width, grid.height, grid.bits));
    let shift = previous.map_or((0, 0), |p| best_shift(grid, p));
    let mut out = vec![RC_FORMAT_VERSION, grid.bits];
    out.extend(grid.width.to_le_bytes());
    out.extend(grid.height.to_le_bytes());
    out.push(if previous.is_some() { FLAG_TEMPORAL } else { 0 });
    out.extend([shift.0 as u8, shift.1 as u8]);
    let enc = std::cell::RefCell::new(Encoder::new(out));
    let mut model = Model::new(grid.bits);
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
        |p, candidate, cell| {
            let same = candidate == value[cell];
            enc.borrow_mut().bit(p, same);
            same
        },
        |tree, cell| {
            let v = value[cell];
            let mut node = 1usize;
            for b in (0..bits).rev() {
                let bit = (v >> b) & 1 == 1;
                enc.borrow_mut().bit(&mut tree[node], bit);
                node = node * 2 + usize::from(bit);
            }
            v
        },
    );
    debug_assert_eq!(decided, grid.indices);
    enc.into_inner().finish()
}

/// Decodes a grid of the model's `expected` shape (width, height, bits); a
/// temporal one needs `previous`. Total: any bytes give a grid or an error,
/// and nothing beyond the expected shape is allocated.
pub fn decode(
    data: &[u8],
    expected: (u16, u16, u8),
    previous: Option<&CodewordGrid>,
) -> Result<CodewordGrid, CodewordRcError> {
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
    if flags & !FLAG_TEMPORAL != 0 {
        return Err(CodewordRcError::Flags(flags));
    }
    let shift = (data[7] as i8, data[8] as i8);
    // unsigned_abs: a hostile -128 has no i8 absolute value.
    let limit = MAX_SHIFT.unsigned_abs();
    if shift.0.unsigned_abs() > limit || shift.1.unsigned_abs() > limit {
        return Err(CodewordRcError::Shift(shift.0, shift.1));
    }
    let previous = if flags & FLAG_TEMPORAL != 0 {
        let p = previous
            .filter(|p| (p.width, p.height, p.bits) == expected)
            .ok_or(CodewordRcError::ReferenceLost)?;
        Some((p.indices.as_slice(), shift))
    } else {
        None
    };
    let (w, h, bits) = (usize::from(found.0), usize::from(found.1), found.2);
    let body = &data[RC_HEADER_BYTES..];
    let dec = std::cell::RefCell::new(Decoder::new(body));
    let mut model = Model::new(bits);
    let mut indices = Vec::with_capacity(w * h);
    code_cells(
        w,
        h,
        previous,
        &mut model,
        &mut indices,
        |p, _, _| dec.borrow_mut().bit(p),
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
    Ok(CodewordGrid {
        width: found.0,
        height: found.1,
        bits,
        indices,
    })
}

/// The edge's side of a grid stream: each frame's grid coded against the one
/// before it, an intra grid (a keyframe) every `keyframe_interval` frames and
/// whenever one is asked for.
pub struct GridStreamEncoder {
    previous: Option<CodewordGrid>,
    keyframe_interval: u32,
    since_keyframe: u32,
}

impl GridStreamEncoder {
    /// `keyframe_interval` 0: only the first frame and those asked for are intra.
    pub fn new(keyframe_interval: u32) -> Self {
        Self {
            previous: None,
            keyframe_interval,
            since_keyframe: 0,
        }
    }

    /// The next grid is coded on its own.
    pub fn request_keyframe(&mut self) {
        self.previous = None;
    }

    pub fn encode(&mut self, grid: CodewordGrid) -> Vec<u8> {
        let due = self.keyframe_interval > 0 && self.since_keyframe >= self.keyframe_interval;
        if due {
            self.previous = None;
        }
        let data = encode(&grid, self.previous.as_ref());
        self.since_keyframe = if is_temporal(&data) == Some(true) {
            self.since_keyframe + 1
        } else {
            1
        };
        self.previous = Some(grid);
        data
    }
}

/// The cloud's side: a run's grids in sequence order. Reads the plain
/// bit-packed format too (it references nothing).
#[derive(Default)]
pub struct GridStreamDecoder {
    /// The last grid decoded, its frame's sequence and payload, while the chain holds.
    previous: Option<(u64, Vec<u8>, CodewordGrid)>,
}

/// Why a grid of a stream did not decode.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum GridStreamError {
    /// A temporal grid whose reference (the frame before) was not decoded.
    #[error("frame {sequence}'s codeword grid needs frame {needed}'s, which was not decoded: waiting for a keyframe")]
    ReferenceLost { sequence: u64, needed: u64 },
    #[error(transparent)]
    Rc(#[from] CodewordRcError),
    #[error(transparent)]
    Packed(#[from] semlink_proto::codewords::CodewordError),
}

impl GridStreamDecoder {
    /// Frame `sequence`'s grid, of the model's `expected` (width, height, bits).
    /// Any failure breaks the chain until the next intra grid.
    pub fn decode(
        &mut self,
        data: &[u8],
        expected: (u16, u16, u8),
        sequence: u64,
    ) -> Result<CodewordGrid, GridStreamError> {
        let previous = self.previous.take();
        // The frame just decoded, sent again byte for byte after a RETRY: its
        // grid, not a decode against itself.
        if let Some((s, payload, g)) = &previous {
            if *s == sequence && payload.as_slice() == data {
                let grid = g.clone();
                self.previous = previous;
                return Ok(grid);
            }
        }
        let grid = if data.first() == Some(&semlink_proto::codewords::FORMAT_VERSION) {
            CodewordGrid::unpack(data)?
        } else {
            let reference = previous
                .as_ref()
                .filter(|(s, ..)| sequence.checked_sub(1) == Some(*s))
                .map(|(.., g)| g);
            match decode(data, expected, reference) {
                Err(CodewordRcError::ReferenceLost) => {
                    return Err(GridStreamError::ReferenceLost {
                        sequence,
                        needed: sequence.saturating_sub(1),
                    })
                }
                other => other?,
            }
        };
        self.previous = Some((sequence, data.to_vec(), grid.clone()));
        Ok(grid)
    }
}

#[cfg(test)]
mod tests;
