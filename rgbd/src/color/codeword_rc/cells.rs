//! A grid's cells, coded in raster order as the questions both ends ask
//! about each ("is it this code?"), and the adaptive contexts they are asked
//! under: the part of [`super`] the encoder and the decoder share, so that
//! they stay mirror images.

use crate::range_coder::Bit;

/// The contexts: fresh for an intra grid; a temporal grid flagged
/// [`FLAG_CARRIED`](super::FLAG_CARRIED) goes on from those its reference frame ended with (a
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
    same_as_successor: [Bit; SUCCESSORS],
    /// Per code, the codes that last replaced it at a cell, latest first.
    successors: Vec<[u16; SUCCESSORS]>,
    pub(super) tree: Vec<Bit>,
    /// This frame's temporal outcome per cell, the next one's context.
    outcomes: Vec<u8>,
}

impl Model {
    pub(super) fn new(bits: u8) -> Self {
        Self {
            same_as_previous: [Bit::default(); 27],
            same_as_left: [Bit::default(); 2],
            same_as_up: Bit::default(),
            same_as_successor: [Bit::default(); SUCCESSORS],
            successors: vec![[NO_CODE; SUCCESSORS]; 1usize << bits],
            tree: vec![Bit::default(); 1usize << bits],
            outcomes: Vec::new(),
        }
    }
}

/// What a temporal grid is coded against.
#[derive(Clone, Copy)]
pub(super) struct Reference<'a> {
    /// The previous frame's codes.
    pub(super) indices: &'a [u16],
    /// The shift (x, y) its cells are read at.
    pub(super) shift: (i8, i8),
    /// Whether a changed cell is also asked about its reference code's
    /// successors ([`FLAG_SUCCESSORS`](super::FLAG_SUCCESSORS)).
    pub(super) successors: bool,
}

/// How many of the codes that last replaced a code a temporal cell is asked
/// about (0.7 of the literals on fr1/rpy at tolerance 2.5 are among 8; 16
/// saves little more).
pub(super) const SUCCESSORS: usize = 8;
/// An empty place in a successor list (a 16-bit grid's code 65535 is thus
/// never asked about, by both ends alike).
const NO_CODE: u16 = u16::MAX;

/// Outcome of a cell's temporal flag, the context of its neighbours' flags.
const NO_FLAG: u8 = 0;
const REPEATED: u8 = 1;
const CHANGED: u8 = 2;

/// Which adaptive bit a cell's question is coded with.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Context {
    Previous(usize),
    Left(usize),
    Up,
    Successor(usize),
}

impl Model {
    pub(crate) fn bit(&mut self, context: Context) -> &mut Bit {
        match context {
            Context::Previous(c) => &mut self.same_as_previous[c],
            Context::Left(c) => &mut self.same_as_left[c],
            Context::Up => &mut self.same_as_up,
            Context::Successor(c) => &mut self.same_as_successor[c],
        }
    }

    pub(crate) fn price(&self, context: Context, yes: bool) -> f32 {
        match context {
            Context::Previous(c) => self.same_as_previous[c].price(yes),
            Context::Left(c) => self.same_as_left[c].price(yes),
            Context::Up => self.same_as_up.price(yes),
            Context::Successor(c) => self.same_as_successor[c].price(yes),
        }
    }

    pub(crate) fn tree(&self) -> &[Bit] {
        &self.tree
    }
}

/// The questions a cell is asked, in order ("is it this code?"), each under
/// its context; a code equal to one asked before is not asked again.
pub(crate) type Questions<'a> = &'a [(Context, u16)];

/// How a cell was sent: the code and which question was answered yes (none:
/// a literal).
pub(crate) type Answer = (u16, Option<usize>);

/// Walks the grid in raster order, giving `cell` each cell's questions; both
/// ends share it so that they stay mirror images. `cell` codes (or reads) the
/// answers and the literal with the model's bits.
pub(super) fn code_cells(
    width: usize,
    height: usize,
    previous: Option<Reference<'_>>,
    model: &mut Model,
    out: &mut Vec<u16>,
    mut cell: impl FnMut(&mut Model, Questions<'_>, usize) -> Answer,
) {
    let successors = previous.is_some_and(|r| r.successors);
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
            let source = previous.and_then(
                |Reference {
                     shift: (dx, dy), ..
                 }| {
                    let (sx, sy) = (x as i64 + i64::from(dx), y as i64 + i64::from(dy));
                    ((0..width as i64).contains(&sx) && (0..height as i64).contains(&sy))
                        .then(|| sy as usize * width + sx as usize)
                },
            );
            let reference = previous.zip(source).map(|(r, j)| r.indices[j]);
            let up_outcome = std::mem::replace(above, NO_FLAG);
            let mut questions = [(Context::Up, 0u16); 3 + SUCCESSORS];
            let mut asked = 0;
            // A code asked about already is not asked again.
            let mut ask = |question: (Context, u16)| {
                if !questions[..asked].iter().any(|q| q.1 == question.1) {
                    questions[asked] = question;
                    asked += 1;
                }
            };
            if let Some(p) = reference {
                let was = source
                    .and_then(|j| before.get(j))
                    .copied()
                    .unwrap_or(NO_FLAG);
                let ctx =
                    usize::from(was) * 9 + usize::from(left_outcome) * 3 + usize::from(up_outcome);
                ask((Context::Previous(ctx), p));
            }
            if let Some(l) = left {
                ask((Context::Left(usize::from(up == Some(l))), l));
            }
            if let Some(u) = up {
                ask((Context::Up, u));
            }
            // `get`: a reference grid built by hand may hold codes beyond 2^bits.
            let list = reference
                .filter(|_| successors)
                .and_then(|p| model.successors.get(usize::from(p)).copied());
            for (rank, &c) in list.iter().flatten().enumerate() {
                if c != NO_CODE {
                    ask((Context::Successor(rank), c));
                }
            }
            let (code, yes) = cell(model, &questions[..asked], i);
            let replaced = reference.filter(|&p| p != code && successors);
            if let Some(list) = replaced.and_then(|p| model.successors.get_mut(usize::from(p))) {
                // Move to front: the latest replacement is asked first.
                let at = list
                    .iter()
                    .position(|&c| c == code)
                    .unwrap_or(SUCCESSORS - 1);
                list.copy_within(0..at, 1);
                list[0] = code;
            }
            if reference.is_some() {
                *above = if yes == Some(0) { REPEATED } else { CHANGED };
                now[i] = *above;
            }
            left_outcome = *above;
            out.push(code);
        }
    }
    model.outcomes = now;
}
