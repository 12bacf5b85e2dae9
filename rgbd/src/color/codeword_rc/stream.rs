//! A run's grids as a stream: the edge codes each against the one before
//! (carrying the contexts), the cloud decodes them in sequence order.

use semlink_proto::codewords::CodewordGrid;

use super::{decode_with, encode_with, is_temporal, CodewordRcError, Model};
use crate::color::codeword_choice::{
    check_rate_tolerance, CodeChoiceError, CodeDistances, RateChoice, DEFAULT_RATE_TOLERANCE,
};

/// The edge's side of a grid stream: each frame's grid coded against the one
/// before it, an intra grid (a keyframe) every `keyframe_interval` frames and
/// whenever one is asked for.
pub struct GridStreamEncoder {
    /// The last grid sent and the contexts it ended with.
    previous: Option<(CodewordGrid, Model)>,
    keyframe_interval: u32,
    since_keyframe: u32,
    /// Rate-aware code choice ([`super::codeword_choice`]); 0: the nearest codes.
    rate_tolerance: f32,
}

impl GridStreamEncoder {
    /// `keyframe_interval` 0: only the first frame and those asked for are intra.
    pub fn new(keyframe_interval: u32) -> Self {
        Self {
            previous: None,
            keyframe_interval,
            since_keyframe: 0,
            rate_tolerance: DEFAULT_RATE_TOLERANCE,
        }
    }

    /// Keeps the rate tolerance; an intra grid every `frames` frames.
    pub fn with_keyframe_interval(mut self, frames: u32) -> Self {
        self.keyframe_interval = frames;
        self
    }

    /// Codes [`encode_choosing`](Self::encode_choosing)'s grids with
    /// rate-aware code choice at `tolerance` mean quantization errors.
    pub fn with_rate_tolerance(mut self, tolerance: f32) -> Result<Self, CodeChoiceError> {
        self.rate_tolerance = check_rate_tolerance(tolerance)?;
        Ok(self)
    }

    /// Whether grids should come with their code distances.
    pub fn chooses_codes(&self) -> bool {
        self.rate_tolerance > 0.0
    }

    /// [`encode`](Self::encode), after moving `nearest`'s cells to cheap codes
    /// within the tolerance when their `distances` are given.
    pub fn encode_choosing(
        &mut self,
        nearest: CodewordGrid,
        distances: Option<&CodeDistances<'_>>,
    ) -> Result<Vec<u8>, CodeChoiceError> {
        let choice = match distances {
            Some(d) if self.chooses_codes() => {
                Some(RateChoice::new(&nearest, d, self.rate_tolerance)?)
            }
            _ => None,
        };
        Ok(self.code(&nearest, choice.as_ref()))
    }

    /// The next grid is coded on its own.
    pub fn request_keyframe(&mut self) {
        self.previous = None;
    }

    fn keyframe_due(&self) -> bool {
        self.keyframe_interval > 0 && self.since_keyframe >= self.keyframe_interval
    }

    pub fn encode(&mut self, grid: CodewordGrid) -> Vec<u8> {
        self.code(&grid, None)
    }

    /// Codes against the previous grid, carrying its contexts (intra when a
    /// keyframe is due); what is sent becomes the next grid's reference.
    fn code(&mut self, nearest: &CodewordGrid, choice: Option<&RateChoice<'_>>) -> Vec<u8> {
        if self.keyframe_due() {
            self.previous = None;
        }
        let previous = self.previous.as_ref().map(|(g, m)| (g, Some(m)));
        let (data, sent, contexts) = encode_with(nearest, previous, choice);
        self.since_keyframe = if is_temporal(&data) == Some(true) {
            self.since_keyframe + 1
        } else {
            1
        };
        self.previous = Some((sent, contexts));
        data
    }
}

/// The cloud's side: a run's grids in sequence order. Reads the plain
/// bit-packed format too (it references nothing).
#[derive(Default)]
pub struct GridStreamDecoder {
    /// The last grid decoded, its frame's sequence and payload, while the chain holds.
    /// Also the contexts it ended with (none for a bit-packed grid).
    previous: Option<(u64, Vec<u8>, CodewordGrid, Option<Model>)>,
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
        if let Some((s, payload, g, _)) = &previous {
            if *s == sequence && payload.as_slice() == data {
                let grid = g.clone();
                self.previous = previous;
                return Ok(grid);
            }
        }
        let (grid, contexts) = if data.first() == Some(&semlink_proto::codewords::FORMAT_VERSION) {
            (CodewordGrid::unpack(data)?, None)
        } else {
            let reference = previous
                .as_ref()
                .filter(|(s, ..)| sequence.checked_sub(1) == Some(*s))
                .map(|(_, _, g, m)| (g, m.as_ref()));
            match decode_with(data, expected, reference) {
                Err(CodewordRcError::ReferenceLost | CodewordRcError::ContextsLost) => {
                    return Err(GridStreamError::ReferenceLost {
                        sequence,
                        needed: sequence.saturating_sub(1),
                    })
                }
                Ok((grid, contexts)) => (grid, Some(contexts)),
                Err(other) => return Err(other.into()),
            }
        };
        self.previous = Some((sequence, data.to_vec(), grid.clone(), contexts));
        Ok(grid)
    }
}
