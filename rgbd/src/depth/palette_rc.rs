//! `palette-rc`: lossless depth coding for structured-light (Kinect v1) depth.
//!
//! Kinect v1 depth is computed from 11-bit disparity, so a frame holds only a
//! few hundred distinct values. Mapping them to dense palette indices, in
//! order, turns "one disparity step" into "index ±1" at any range, and the
//! residuals become tiny. Then:
//! 1. the validity mask (depth 0 = no reading) as per-row run lengths;
//! 2. each valid pixel's index predicted by the median edge detector (LOCO-I)
//!    from its left, upper, upper-left and upper-right neighbours, and the
//!    residual coded with an adaptive binary range coder in one of 343 contexts
//!    made of the quantised local gradients (16 more for pixels next to holes).
//!
//! Stream: version byte, palette length and values (varint deltas), then the
//! range-coded mask and residuals. Still lossless for any u16 image: a frame
//! with many distinct values just gets a bigger palette.

use crate::range_coder::{Bit, Decoder, Encoder, GammaModel};
use crate::{RgbdError, RgbdResult};

const VERSION: u8 = 1;
const GRADIENT_CONTEXTS: usize = 343;
const CONTEXTS: usize = GRADIENT_CONTEXTS + 16;
/// Magnitudes 1..=UNARY are coded in unary; larger ones escape to a gamma code.
const UNARY: u32 = 12;
const MAG_MODELS: usize = 6;

struct Models {
    zero: Vec<Bit>,
    sign: Vec<Bit>,
    magnitude: Vec<[Bit; MAG_MODELS]>,
    escape: GammaModel,
    runs: [GammaModel; 2],
}

impl Models {
    fn new() -> Self {
        Self {
            zero: vec![Bit::default(); CONTEXTS],
            sign: vec![Bit::default(); CONTEXTS],
            magnitude: vec![[Bit::default(); MAG_MODELS]; CONTEXTS],
            escape: GammaModel::default(),
            runs: [GammaModel::default(), GammaModel::default()],
        }
    }
}

pub fn encode(pixels: &[u16], width: usize) -> Vec<u8> {
    let (palette, lut) = build_palette(pixels);
    let mut out = vec![VERSION];
    write_varint(&mut out, palette.len() as u32);
    let mut prev = 0u16;
    for &v in &palette {
        write_varint(&mut out, u32::from(v - prev));
        prev = v;
    }
    let index: Vec<u16> = pixels.iter().map(|&v| lut[v as usize]).collect();
    let mut enc = Encoder::new(out);
    let mut m = Models::new();
    for row in index.chunks(width) {
        let mut x = 0;
        let mut valid = false;
        while x < row.len() {
            let run = row[x..].iter().take_while(|&&i| (i != 0) == valid).count();
            // Every run but a row's first is at least one pixel long.
            let coded = if x == 0 { run } else { run - 1 };
            m.runs[usize::from(valid)].encode(&mut enc, coded as u32);
            x += run;
            valid = !valid;
        }
    }
    let mut last = 0i32;
    for (y, row) in index.chunks(width).enumerate() {
        for (x, &v) in row.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let i = y * width + x;
            let (ctx, pred) = context(&index, width, x, i, last);
            let r = i32::from(v) - pred;
            enc.bit(&mut m.zero[ctx], r != 0);
            if r != 0 {
                enc.bit(&mut m.sign[ctx], r < 0);
                let mag = r.unsigned_abs() - 1;
                for k in 0..UNARY {
                    let more = mag > k;
                    enc.bit(
                        &mut m.magnitude[ctx][(k as usize).min(MAG_MODELS - 1)],
                        more,
                    );
                    if !more {
                        break;
                    }
                }
                if mag >= UNARY {
                    m.escape.encode(&mut enc, mag - UNARY);
                }
            }
            last = i32::from(v);
        }
    }
    enc.finish()
}

pub fn decode(data: &[u8], width: usize, height: usize) -> RgbdResult<Vec<u16>> {
    let err = |why: &str| RgbdError::corrupt("palette-rc", why);
    let (&version, mut rest) = data.split_first().ok_or_else(|| err("empty payload"))?;
    if version != VERSION {
        return Err(err("unknown version"));
    }
    let n = read_varint(&mut rest).ok_or_else(|| err("truncated palette"))? as usize;
    if n > usize::from(u16::MAX) {
        return Err(err("palette too large"));
    }
    let mut palette = Vec::with_capacity(n + 1);
    palette.push(0u16);
    let mut value = 0u32;
    for _ in 0..n {
        let delta = read_varint(&mut rest).ok_or_else(|| err("truncated palette"))?;
        value = value
            .checked_add(delta)
            .filter(|&v| delta != 0 && v <= u32::from(u16::MAX))
            .ok_or_else(|| err("palette not strictly increasing u16 values"))?;
        palette.push(value as u16);
    }
    let total = width
        .checked_mul(height)
        .ok_or_else(|| err("frame size overflows"))?;
    let mut index = vec![0u16; total];
    let mut valid = vec![false; total];
    let mut dec = Decoder::new(rest);
    let mut m = Models::new();
    for y in 0..height {
        let row = &mut valid[y * width..(y + 1) * width];
        let mut x = 0;
        let mut run_valid = false;
        let mut first_run = true;
        while x < width {
            let coded = m.runs[usize::from(run_valid)]
                .decode(&mut dec)
                .ok_or_else(|| err("bad run length"))? as usize;
            let run = if x == 0 { coded } else { coded + 1 };
            // Only a row's first run may be empty (the row starts with a valid
            // pixel): a second empty run would never move on, so is corrupt.
            if run == 0 && !first_run {
                return Err(err("empty run"));
            }
            if run > width - x {
                return Err(err("run past the end of a row"));
            }
            first_run = false;
            row[x..x + run].fill(run_valid);
            x += run;
            run_valid = !run_valid;
        }
    }
    if dec.overrun() {
        return Err(err("truncated"));
    }
    let mut last = 0i32;
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if !valid[i] {
                continue;
            }
            let (ctx, pred) = context(&index, width, x, i, last);
            let mut r = 0i32;
            if dec.bit(&mut m.zero[ctx]) {
                let negative = dec.bit(&mut m.sign[ctx]);
                let mut mag = 0u32;
                while mag < UNARY
                    && dec.bit(&mut m.magnitude[ctx][(mag as usize).min(MAG_MODELS - 1)])
                {
                    mag += 1;
                }
                if mag >= UNARY {
                    mag = m
                        .escape
                        .decode(&mut dec)
                        .ok_or_else(|| err("bad escape"))?
                        .saturating_add(UNARY);
                }
                let abs = i64::from(mag) + 1;
                r = i32::try_from(if negative { -abs } else { abs })
                    .map_err(|_| err("residual out of range"))?;
            }
            let v = pred
                .checked_add(r)
                .ok_or_else(|| err("residual out of range"))?;
            if v < 1 || v as usize > n {
                return Err(err("palette index out of range"));
            }
            index[i] = v as u16;
            last = v;
            if dec.overrun() {
                return Err(err("truncated"));
            }
        }
    }
    Ok(index.into_iter().map(|i| palette[usize::from(i)]).collect())
}

/// Sorted distinct non-zero values, and the value → 1-based index table (0 ↦ 0).
fn build_palette(pixels: &[u16]) -> (Vec<u16>, Vec<u16>) {
    let mut present = vec![false; 1 << 16];
    for &v in pixels {
        present[v as usize] = true;
    }
    let mut lut = vec![0u16; 1 << 16];
    let mut palette = Vec::new();
    for v in 1..=u16::MAX {
        if present[v as usize] {
            palette.push(v);
            lut[v as usize] = palette.len() as u16;
        }
    }
    (palette, lut)
}

/// Context and prediction of pixel `i` (column `x`) from its causal neighbours. A
/// neighbour is valid when its index is non-zero: all four precede `i` in raster
/// order, so the decoder sees exactly what the encoder saw. The caller passes the
/// column it already knows (no division per pixel: 3–10 % of the encoder's time).
#[inline]
fn context(index: &[u16], width: usize, x: usize, i: usize, last: i32) -> (usize, i32) {
    debug_assert_eq!(x, i % width);
    if i > width && x > 0 && x + 1 < width {
        // Interior pixel: one bounds check for the upper row.
        let up = &index[i - width - 1..i - width + 2];
        let (c, b, e, a) = (up[0], up[1], up[2], index[i - 1]);
        if a != 0 && b != 0 && c != 0 && e != 0 {
            let (a, b, c, e) = (i32::from(a), i32::from(b), i32::from(c), i32::from(e));
            let ctx = (quantise(b - c) * 7 + quantise(a - c)) * 7 + quantise(e - b);
            return (ctx, median_edge(a, b, c));
        }
    }
    let has_up = i >= width;
    let get = |ok: bool, j: usize| {
        if ok && index[j] != 0 {
            Some(i32::from(index[j]))
        } else {
            None
        }
    };
    let a = get(x > 0, i.wrapping_sub(1));
    let b = get(has_up, i.wrapping_sub(width));
    let c = get(has_up && x > 0, i.wrapping_sub(width + 1));
    let e = get(
        has_up && x + 1 < width,
        i.wrapping_sub(width).wrapping_add(1),
    );
    if let (Some(a), Some(b), Some(c), Some(e)) = (a, b, c, e) {
        let ctx = (quantise(b - c) * 7 + quantise(a - c)) * 7 + quantise(e - b);
        return (ctx, median_edge(a, b, c));
    }
    let pattern = usize::from(a.is_some())
        | usize::from(b.is_some()) << 1
        | usize::from(c.is_some()) << 2
        | usize::from(e.is_some()) << 3;
    let pred = a.or(b).or(e).or(c).unwrap_or(last);
    (GRADIENT_CONTEXTS + pattern, pred)
}

/// LOCO-I's median edge detector.
#[inline]
fn median_edge(a: i32, b: i32, c: i32) -> i32 {
    if c >= a.max(b) {
        a.min(b)
    } else if c <= a.min(b) {
        a.max(b)
    } else {
        a + b - c
    }
}

/// Gradient → 0..7: 0, ±1, ±2..3, ±4 and more.
#[inline]
fn quantise(d: i32) -> usize {
    let level = match d.unsigned_abs() {
        0 => 0,
        1 => 1,
        2..=3 => 2,
        _ => 3,
    };
    (3 + d.signum() * level) as usize
}

fn write_varint(out: &mut Vec<u8>, mut v: u32) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn read_varint(data: &mut &[u8]) -> Option<u32> {
    let mut v = 0u32;
    for shift in (0..35).step_by(7) {
        let (&b, rest) = data.split_first()?;
        *data = rest;
        v |= u32::from(b & 0x7F).checked_shl(shift)?;
        if b & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_edge_and_quantise() {
        assert_eq!(median_edge(5, 9, 10), 5);
        assert_eq!(median_edge(5, 9, 1), 9);
        assert_eq!(median_edge(5, 9, 7), 7);
        assert_eq!(quantise(0), 3);
        assert_eq!(quantise(-1), 2);
        assert_eq!(quantise(100), 6);
        assert_eq!(quantise(-3), 1);
    }

    /// A payload: version, the palette as deltas, then `coded` as range-coder bytes.
    fn payload(deltas: &[u32], coded: &[u8]) -> Vec<u8> {
        let mut out = vec![VERSION];
        write_varint(&mut out, deltas.len() as u32);
        for &d in deltas {
            write_varint(&mut out, d);
        }
        out.extend_from_slice(coded);
        out
    }

    #[test]
    fn palette_deltas_that_overflow_are_refused() {
        for deltas in [
            vec![u32::MAX, 2],
            vec![60_000, 60_000],
            vec![1, 0],
            vec![u32::MAX],
        ] {
            let e = decode(&payload(&deltas, &[0; 16]), 4, 4).unwrap_err();
            assert!(e.to_string().contains("palette"), "{deltas:?}: {e}");
        }
    }

    #[test]
    fn runs_that_never_advance_end_in_an_error() {
        // All-zero coder bytes decode as empty runs: before, the first row's
        // run loop spun on x == 0 forever.
        let started = std::time::Instant::now();
        for coded in [vec![0u8; 64], vec![], vec![0xFF; 3]] {
            assert!(decode(&payload(&[100], &coded), 640, 480).is_err());
        }
        assert!(started.elapsed() < std::time::Duration::from_secs(5));
    }

    #[test]
    fn a_frame_size_that_overflows_is_refused() {
        let good = encode(&[1, 2, 3, 4], 2);
        assert!(decode(&good, usize::MAX, 2).is_err());
        assert_eq!(decode(&good, 2, 2).unwrap(), vec![1, 2, 3, 4]);
    }

    #[test]
    fn varint_round_trip() {
        for v in [0, 1, 127, 128, 300, u32::MAX] {
            let mut out = Vec::new();
            write_varint(&mut out, v);
            let mut s = out.as_slice();
            assert_eq!(read_varint(&mut s), Some(v));
            assert!(s.is_empty());
        }
    }
}
