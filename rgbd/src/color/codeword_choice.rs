//! Rate-aware code choice on the edge: where a cell's nearest codeword is
//! only a little nearer than one the grid coder gets almost for free (the
//! previous frame's code at this cell moved by the frame's shift, the left
//! neighbour's, the upper one's, a recent successor of the previous code: the
//! questions [`super::codeword_rc`] asks before a literal), send the cheap one. H.264 encoders do the same with skip blocks:
//! a 30 fps stream's cells mostly re-find the code they had, or a neighbour
//! of it, and a repeated code costs a fraction of a bit where a changed one
//! costs the 8-bit literal.
//!
//! The choice is made inside the coder ([`super::codeword_rc`]), as a
//! rate–distortion trade: of every way the coder could send the cell (a yes
//! to one of its questions, after the noes before it, or a literal) it takes
//! the one of least extra distance plus `lambda` times its bits, priced from
//! the coder's adaptive state at that moment. Taking the first acceptable
//! question instead, as this did at first, costs 5 % more bytes at the same
//! latent error on fr1/rpy.
//!
//! Each cell is judged against its own embedding in this frame, not the
//! frame before's, so the error a repeat admits never accumulates over frames:
//! it is at most the tolerance, in every frame. Nothing changes on the wire
//! or at the cloud; a tolerance of 0 gives the nearest codes, bit for bit.

use semlink_proto::codewords::CodewordGrid;

use crate::color::codeword_rc::{Model, Questions};
use crate::range_coder::Bit;

/// `tolerance`: the frame's mean quantization errors one literal's worth of
/// bits (8 for K = 256) is traded for; 0 turns the choice off.
pub const DEFAULT_RATE_TOLERANCE: f32 = 0.0;
/// Tolerances beyond this would let a cell take any code: refused.
pub const MAX_RATE_TOLERANCE: f32 = 16.0;

/// Squared distances of a frame's embeddings to every codeword, code-major
/// (`[K, cells]`, the layout of the encoder's 1x1 distance convolution), each
/// cell's up to a constant of its own (`‖e_k‖² − 2 z·e_k` serves), and the
/// frame's mean quantization error `mean ‖z − e_best‖²` they are judged in.
#[derive(Debug, Clone, Copy)]
pub struct CodeDistances<'a> {
    pub by_code: &'a [f32],
    pub cells: usize,
    pub mean_error: f32,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CodeChoiceError {
    #[error("{found} code distances for a grid of {cells} cells and {codes} codes")]
    Distances {
        found: usize,
        cells: usize,
        codes: usize,
    },
    #[error("rate tolerance {0} outside 0..={MAX_RATE_TOLERANCE}")]
    Tolerance(f32),
}

/// `tolerance`, if the choice can take it: within `0..=MAX_RATE_TOLERANCE`.
pub fn check_rate_tolerance(tolerance: f32) -> Result<f32, CodeChoiceError> {
    if (0.0..=MAX_RATE_TOLERANCE).contains(&tolerance) {
        Ok(tolerance)
    } else {
        Err(CodeChoiceError::Tolerance(tolerance))
    }
}

impl CodeDistances<'_> {
    fn at(&self, cell: usize, code: u16) -> f32 {
        self.by_code[usize::from(code) * self.cells + cell]
    }
}

/// The grid coder's side of the choice: which code a cell is sent as. A
/// rate–distortion choice (H.264 encoders make it for their modes): a cell
/// is sent as the code that minimises `distance + lambda * bits`, with bits
/// priced from the coder's adaptive state at that moment.
pub(crate) struct RateChoice<'a> {
    distances: &'a CodeDistances<'a>,
    /// Squared distance one bit is worth: the tolerance's mean errors per
    /// literal's worth of bits.
    lambda: f32,
    /// Codes with a distance: `distances.by_code.len() / cells`.
    known: usize,
}

/// The price of sending `v` through the literal bit tree as it stands.
pub(crate) fn literal_price(tree: &[Bit], v: u16, bits: u8) -> f32 {
    let mut node = 1usize;
    let mut total = 0.0;
    for b in (0..bits).rev() {
        let bit = (v >> b) & 1 == 1;
        total += tree.get(node).map_or(1.0, |p| p.price(bit));
        node = node * 2 + usize::from(bit);
    }
    total
}

impl<'a> RateChoice<'a> {
    pub(crate) fn new(
        nearest: &CodewordGrid,
        distances: &'a CodeDistances<'a>,
        tolerance: f32,
    ) -> Result<Self, CodeChoiceError> {
        let tolerance = check_rate_tolerance(tolerance)?;
        let cells = nearest.indices.len();
        let codes = 1usize << nearest.bits;
        let used = nearest
            .indices
            .iter()
            .map(|&c| usize::from(c) + 1)
            .max()
            .unwrap_or(0);
        if cells == 0 || distances.cells != cells || distances.by_code.len() < cells * used {
            return Err(CodeChoiceError::Distances {
                found: distances.by_code.len(),
                cells,
                codes,
            });
        }
        let lambda = tolerance * distances.mean_error / f32::from(nearest.bits.max(1));
        Ok(Self {
            distances,
            lambda: if lambda.is_finite() {
                lambda.max(0.0)
            } else {
                0.0
            },
            known: (distances.by_code.len() / cells).min(codes),
        })
    }

    /// How much farther than the nearest `code` is from the cell's embedding.
    fn excess(&self, cell: usize, nearest: u16, code: u16) -> f32 {
        if usize::from(code) >= self.known {
            return f32::INFINITY;
        }
        self.distances.at(cell, code) - self.distances.at(cell, nearest)
    }

    /// How the cell whose nearest code is `nearest` is sent, given the
    /// coder's `questions` and `model` as they stand: the answer (which
    /// question gets a yes, or none) and the code, of least distance plus
    /// priced bits over every way the coder could send it.
    pub(crate) fn choose(
        &self,
        cell: usize,
        nearest: u16,
        questions: Questions<'_>,
        model: &Model,
        bits: u8,
    ) -> (Option<usize>, u16) {
        let exact = questions.iter().position(|q| q.1 == nearest);
        if self.lambda <= 0.0 {
            return (exact, nearest);
        }
        // Bits of the "no"s before each question.
        let mut refused = 0.0;
        let mut best = (None, nearest, f32::INFINITY);
        for (j, &(context, code)) in questions.iter().enumerate() {
            let cost = self.excess(cell, nearest, code)
                + self.lambda * (refused + model.price(context, true));
            if cost < best.2 {
                best = (Some(j), code, cost);
            }
            refused += model.price(context, false);
        }
        if exact.is_none() {
            let (v, excess, price) =
                self.cheapest_literal(cell, nearest, questions, model.tree(), bits);
            let cost = excess + self.lambda * (refused + price);
            if cost < best.2 {
                best = (None, v, cost);
            }
        }
        (best.0, best.1)
    }

    /// The literal that minimises distance plus priced bits under `tree`,
    /// other than the codes the questions offered: the code, its extra
    /// distance and its price in bits.
    fn cheapest_literal(
        &self,
        cell: usize,
        nearest: u16,
        questions: Questions<'_>,
        tree: &[Bit],
        bits: u8,
    ) -> (u16, f32, f32) {
        let price = literal_price(tree, nearest, bits);
        let mut best = (nearest, self.excess(cell, nearest, nearest), price);
        // No literal saves more than its own price.
        let reach = self.lambda * price;
        let mut least = reach;
        for code in 0..self.known as u16 {
            let excess = self.excess(cell, nearest, code);
            if code != nearest && excess < reach && !questions.iter().any(|q| q.1 == code) {
                let price = literal_price(tree, code, bits);
                let j = excess + self.lambda * price;
                if j < least {
                    (best, least) = ((code, excess, price), j);
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::codeword_rc::{decode, encode_with};

    /// A 4x1 grid of 4 codes; code c sits at distance (z_i − c)² from cell i's
    /// embedding z_i.
    fn frame(z: &[f32]) -> (CodewordGrid, Vec<f32>) {
        let cells = z.len();
        let mut by_code = vec![0.0; 4 * cells];
        for c in 0..4 {
            for (i, zi) in z.iter().enumerate() {
                by_code[c * cells + i] = (zi - c as f32).powi(2);
            }
        }
        let nearest = z.iter().map(|v| v.round().clamp(0.0, 3.0) as u16).collect();
        (
            CodewordGrid::new(cells as u16, 1, 2, nearest).unwrap(),
            by_code,
        )
    }

    /// Codes with the choice, checks the bytes decode to the grid it reports.
    fn sent(
        g: &CodewordGrid,
        previous: Option<&CodewordGrid>,
        d: &[f32],
        tolerance: f32,
    ) -> CodewordGrid {
        let dist = CodeDistances {
            by_code: d,
            cells: g.indices.len(),
            mean_error: 0.1,
        };
        let choice = RateChoice::new(g, &dist, tolerance).unwrap();
        let (data, sent, _) = encode_with(g, previous.map(|p| (p, None)), Some(&choice));
        let decoded = decode(&data, (g.width, g.height, g.bits), previous).unwrap();
        assert_eq!(decoded, sent);
        sent
    }

    #[test]
    fn zero_tolerance_keeps_the_nearest_codes() {
        let (g, d) = frame(&[0.1, 1.4, 2.6, 3.0]);
        assert_eq!(sent(&g, None, &d, 0.0), g);
    }

    #[test]
    fn a_near_tie_takes_the_left_neighbours_code_and_a_clear_win_does_not() {
        // Cell 1 (1.45) is nearly as close to 2 as to 1.
        let (g, d) = frame(&[2.0, 1.45, 0.0, 0.0]);
        assert_eq!(g.indices, vec![2, 1, 0, 0]);
        // 0.55² − 0.45² = 0.1: one mean error.
        assert_eq!(sent(&g, None, &d, 1.5).indices, vec![2, 2, 0, 0]);
        assert_eq!(sent(&g, None, &d, 0.5).indices, g.indices);
    }

    #[test]
    fn the_previous_frames_code_is_preferred_and_judged_against_this_frame() {
        let (g, d) = frame(&[1.45, 0.0, 3.0, 3.0]);
        let previous = CodewordGrid::new(4, 1, 2, vec![2, 3, 3, 3]).unwrap();
        // Cell 0 repeats 2 (0.1 worse), cell 1 keeps 0 (3 would cost 9).
        assert_eq!(sent(&g, Some(&previous), &d, 1.5).indices, vec![2, 0, 3, 3]);
    }

    #[test]
    fn an_acceptable_question_gives_way_to_a_cheaper_one_after_it() {
        // Cell 1 (1.45): the previous frame's 2 is 0.1 farther than its
        // nearest 1, worth the bits of one "no" and a literal; but its left
        // neighbour has 1, for one more "no": 0.15 in all against 0.175.
        let (g, d) = frame(&[1.0, 1.45, 3.0, 3.0]);
        let previous = CodewordGrid::new(4, 1, 2, vec![1, 2, 3, 3]).unwrap();
        assert_eq!(sent(&g, Some(&previous), &d, 1.5).indices, vec![1, 1, 3, 3]);
    }

    #[test]
    fn a_literal_takes_the_code_the_tree_has_seen_when_both_are_within_reach() {
        // Every odd cell is a literal, far from its neighbours' codes.
        let z = [0.0, 2.0, 0.0, 2.0, 0.0, 2.0, 0.0, 1.52, 0.0];
        let (g, d) = frame(&z);
        assert_eq!(g.indices[7], 2);
        let chosen = sent(&g, None, &d, 4.0);
        // 1.52 is 0.04 nearer 2 than 1 (0.23 against 0.27): 2, the code the
        // tree has been sent three times, stays.
        assert_eq!(chosen.indices[7], 2);
        let (g, d) = frame(&[0.0, 1.0, 3.0, 1.0, 3.0, 1.0, 3.0, 1.52, 3.0]);
        assert_eq!(g.indices[7], 2);
        // Now the tree has seen 1 three times and never 2: 1 is cheaper by
        // more bits than 0.04 is worth at 0.2 a bit, and not at 0.025.
        assert_eq!(sent(&g, None, &d, 4.0).indices[7], 1);
        assert_eq!(sent(&g, None, &d, 0.5).indices[7], 2);
    }

    #[test]
    fn short_distances_and_wild_tolerances_are_refused() {
        let (g, d) = frame(&[0.0, 1.0, 2.0, 3.0]);
        let dist = CodeDistances {
            by_code: &d[..8],
            cells: 4,
            mean_error: 0.1,
        };
        assert!(matches!(
            RateChoice::new(&g, &dist, 1.0),
            Err(CodeChoiceError::Distances { .. })
        ));
        let dist = CodeDistances {
            by_code: &d,
            cells: 4,
            mean_error: 0.1,
        };
        for t in [-1.0, f32::NAN, MAX_RATE_TOLERANCE + 1.0] {
            assert!(RateChoice::new(&g, &dist, t).is_err());
        }
    }
}
