//! RVL (Wilson, "Fast Lossless Depth Image Compression", ISS 2017), then zstd.
//!
//! Written by hand: RVL is a 40-line algorithm with no maintained crate. Zero
//! runs and non-zero runs alternate; non-zero values are delta-coded, zigzagged
//! and written as variable-length nibbles (3 data bits + continuation) packed
//! into little-endian u32 words, most significant nibble first.

use crate::{RgbdError, RgbdResult};

pub fn encode(pixels: &[u16]) -> Vec<u8> {
    let mut w = NibbleWriter::default();
    let mut previous: i32 = 0;
    let mut i = 0;
    while i < pixels.len() {
        let zeros = pixels[i..].iter().take_while(|&&v| v == 0).count();
        w.vle(zeros as u32);
        i += zeros;
        let nonzeros = pixels[i..].iter().take_while(|&&v| v != 0).count();
        w.vle(nonzeros as u32);
        for &v in &pixels[i..i + nonzeros] {
            let delta = i32::from(v) - previous;
            w.vle(((delta << 1) ^ (delta >> 31)) as u32);
            previous = i32::from(v);
        }
        i += nonzeros;
    }
    w.finish()
}

pub fn decode(data: &[u8], pixels: usize) -> RgbdResult<Vec<u16>> {
    let err = |why: &str| RgbdError::corrupt("rvl", why);
    let mut r = NibbleReader::new(data);
    let mut out = Vec::with_capacity(pixels);
    let mut previous: i32 = 0;
    while out.len() < pixels {
        let zeros = r.vle().ok_or_else(|| err("truncated"))? as usize;
        if zeros > pixels - out.len() {
            return Err(err("zero run past the end of the frame"));
        }
        out.resize(out.len() + zeros, 0);
        if out.len() == pixels {
            break;
        }
        let nonzeros = r.vle().ok_or_else(|| err("truncated"))? as usize;
        if nonzeros > pixels - out.len() {
            return Err(err("value run past the end of the frame"));
        }
        for _ in 0..nonzeros {
            let z = r.vle().ok_or_else(|| err("truncated"))?;
            let delta = ((z >> 1) as i32) ^ -((z & 1) as i32);
            let v = previous.wrapping_add(delta);
            if !(1..=i32::from(u16::MAX)).contains(&v) {
                return Err(err("value out of range"));
            }
            out.push(v as u16);
            previous = v;
        }
    }
    Ok(out)
}

pub fn encode_zstd(pixels: &[u16], level: i32) -> RgbdResult<Vec<u8>> {
    zstd::bulk::compress(&encode(pixels), level)
        .map_err(|e| RgbdError::corrupt("rvl+zstd", e.to_string()))
}

pub fn decode_zstd(data: &[u8], pixels: usize) -> RgbdResult<Vec<u16>> {
    // RVL never needs more than 6 nibbles per pixel plus run lengths.
    let bound = 8 * pixels + 64;
    let rvl = zstd::bulk::decompress(data, bound)
        .map_err(|e| RgbdError::corrupt("rvl+zstd", e.to_string()))?;
    decode(&rvl, pixels)
}

#[derive(Default)]
struct NibbleWriter {
    out: Vec<u8>,
    word: u32,
    nibbles: u32,
}

impl NibbleWriter {
    fn vle(&mut self, mut value: u32) {
        loop {
            let mut nibble = value & 0x7;
            value >>= 3;
            if value != 0 {
                nibble |= 0x8;
            }
            self.word = (self.word << 4) | nibble;
            self.nibbles += 1;
            if self.nibbles == 8 {
                self.out.extend_from_slice(&self.word.to_le_bytes());
                self.word = 0;
                self.nibbles = 0;
            }
            if value == 0 {
                break;
            }
        }
    }

    fn finish(mut self) -> Vec<u8> {
        if self.nibbles > 0 {
            let word = self.word << (4 * (8 - self.nibbles));
            self.out.extend_from_slice(&word.to_le_bytes());
        }
        self.out
    }
}

struct NibbleReader<'a> {
    words: std::slice::ChunksExact<'a, u8>,
    word: u32,
    nibbles: u32,
}

impl<'a> NibbleReader<'a> {
    fn new(data: &'a [u8]) -> Self {
        Self {
            words: data.chunks_exact(4),
            word: 0,
            nibbles: 0,
        }
    }

    fn nibble(&mut self) -> Option<u32> {
        if self.nibbles == 0 {
            let w = self.words.next()?;
            self.word = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
            self.nibbles = 8;
        }
        self.nibbles -= 1;
        Some((self.word >> (4 * self.nibbles)) & 0xF)
    }

    fn vle(&mut self) -> Option<u32> {
        let mut value = 0u32;
        for shift in (0..33).step_by(3) {
            let nibble = self.nibble()?;
            value |= (nibble & 0x7) << shift;
            if nibble & 0x8 == 0 {
                return Some(value);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_paper_bit_layout() {
        // zeros 2 -> nibble 2; nonzeros 1 -> 1; delta 5, zigzag 10 = 2 + 8*1 -> nibbles A, 1.
        let enc = encode(&[0, 0, 5]);
        let word = u32::from_le_bytes([enc[0], enc[1], enc[2], enc[3]]);
        assert_eq!(word, 0x21A1_0000);
        assert_eq!(decode(&enc, 3).unwrap(), vec![0, 0, 5]);
    }

    #[test]
    fn rejects_runs_past_the_frame() {
        let enc = encode(&[0, 0, 0, 0]);
        assert!(decode(&enc, 2).is_err());
    }
}
