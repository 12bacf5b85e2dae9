//! Adaptive binary range coder (the LZMA one: 32-bit range, 11-bit
//! probabilities, carry propagation through a cached byte).
//!
//! Written by hand because no maintained crate exposes an adaptive *binary*
//! range coder as a library (lzma-rs and xz2 keep theirs private; constriction
//! codes static categorical models). It is ~100 lines and fully determined by
//! the LZMA specification, which is what this follows.

const PROB_BITS: u32 = 11;
const PROB_ONE: u16 = 1 << PROB_BITS;
/// Adaptation speed: a probability moves 1/2^ADAPT of the way per bit.
const ADAPT: u32 = 4;
const TOP: u32 = 1 << 24;

/// Probability that the next bit is 0, in units of 1/2048.
#[derive(Clone, Copy)]
pub struct Bit(u16);

impl Default for Bit {
    fn default() -> Self {
        Self(PROB_ONE / 2)
    }
}

/// Probabilities are priced in steps of 2^PRICE_SHIFT (LZMA's price table).
const PRICE_SHIFT: u32 = 4;

fn price_table() -> &'static [f32] {
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        (0..PROB_ONE >> PRICE_SHIFT)
            .map(|i| {
                let p = (f32::from(i) + 0.5) * f32::from(1u16 << PRICE_SHIFT) / f32::from(PROB_ONE);
                -p.log2()
            })
            .collect()
    })
}

impl Bit {
    /// What coding `bit` would cost now, in bits (an estimate, for choices).
    pub fn price(self, bit: bool) -> f32 {
        let p0 = if bit { PROB_ONE - self.0 } else { self.0 };
        price_table()[usize::from(p0 >> PRICE_SHIFT)]
    }
}

pub struct Encoder {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
}

impl Encoder {
    pub fn new(out: Vec<u8>) -> Self {
        Self {
            low: 0,
            range: u32::MAX,
            cache: 0,
            cache_size: 1,
            out,
        }
    }

    #[inline]
    pub fn bit(&mut self, p: &mut Bit, bit: bool) {
        let bound = (self.range >> PROB_BITS) * u32::from(p.0);
        if bit {
            self.low += u64::from(bound);
            self.range -= bound;
            p.0 -= p.0 >> ADAPT;
        } else {
            self.range = bound;
            p.0 += (PROB_ONE - p.0) >> ADAPT;
        }
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    /// `count` equiprobable bits of `value`, most significant first.
    pub fn direct(&mut self, value: u32, count: u32) {
        for i in (0..count).rev() {
            self.range >>= 1;
            if (value >> i) & 1 == 1 {
                self.low += u64::from(self.range);
            }
            while self.range < TOP {
                self.range <<= 8;
                self.shift_low();
            }
        }
    }

    fn shift_low(&mut self) {
        if self.low < 0xFF00_0000 || self.low > 0xFFFF_FFFF {
            let carry = (self.low >> 32) as u8;
            let mut byte = self.cache;
            loop {
                self.out.push(byte.wrapping_add(carry));
                byte = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = ((self.low >> 24) & 0xFF) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }

    pub fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        self.out
    }
}

/// Reading past the end yields zero bytes; [`Decoder::overrun`] tells the caller
/// the stream was short, so a truncated payload is reported, never a panic.
pub struct Decoder<'a> {
    data: &'a [u8],
    pos: usize,
    code: u32,
    range: u32,
}

impl<'a> Decoder<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        let mut d = Self {
            data,
            pos: 0,
            code: 0,
            range: u32::MAX,
        };
        for _ in 0..5 {
            d.code = (d.code << 8) | u32::from(d.next_byte());
        }
        d
    }

    #[inline]
    fn next_byte(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    #[inline]
    pub fn bit(&mut self, p: &mut Bit) -> bool {
        let bound = (self.range >> PROB_BITS) * u32::from(p.0);
        let bit = if self.code < bound {
            self.range = bound;
            p.0 += (PROB_ONE - p.0) >> ADAPT;
            false
        } else {
            self.code -= bound;
            self.range -= bound;
            p.0 -= p.0 >> ADAPT;
            true
        };
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | u32::from(self.next_byte());
        }
        bit
    }

    pub fn direct(&mut self, count: u32) -> u32 {
        let mut value = 0;
        for _ in 0..count {
            self.range >>= 1;
            let bit = self.code >= self.range;
            if bit {
                self.code -= self.range;
            }
            value = (value << 1) | u32::from(bit);
            while self.range < TOP {
                self.range <<= 8;
                self.code = (self.code << 8) | u32::from(self.next_byte());
            }
        }
        value
    }

    /// True when more bytes were consumed than the stream holds.
    pub fn overrun(&self) -> bool {
        self.pos > self.data.len() + 4
    }
}

/// Adaptive Elias-gamma code for unbounded non-negative integers: the exponent
/// in unary with adaptive bits, the mantissa as direct bits.
pub struct GammaModel {
    prefix: [Bit; 33],
}

impl Default for GammaModel {
    fn default() -> Self {
        Self {
            prefix: [Bit::default(); 33],
        }
    }
}

impl GammaModel {
    pub fn encode(&mut self, enc: &mut Encoder, value: u32) {
        let v = u64::from(value) + 1;
        let bits = 64 - v.leading_zeros() - 1;
        for i in 0..bits {
            enc.bit(&mut self.prefix[i as usize], true);
        }
        enc.bit(&mut self.prefix[bits as usize], false);
        enc.direct((v & ((1 << bits) - 1)) as u32, bits);
    }

    /// `None` when the exponent is out of range (a corrupt stream).
    pub fn decode(&mut self, dec: &mut Decoder) -> Option<u32> {
        let mut bits = 0u32;
        while dec.bit(&mut self.prefix[bits as usize]) {
            bits += 1;
            if bits > 32 {
                return None;
            }
        }
        let v = (1u64 << bits) | u64::from(dec.direct(bits));
        u32::try_from(v - 1).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_direct_and_gamma_round_trip() {
        let mut enc = Encoder::new(Vec::new());
        let mut probs = [Bit::default(); 4];
        let mut gamma = GammaModel::default();
        let mut values: Vec<u32> = (0..5000u32)
            .map(|i| i.wrapping_mul(2_654_435_761) >> (i % 32))
            .collect();
        values.extend([0, 1, u32::MAX, u32::MAX - 1]);
        for (i, &v) in values.iter().enumerate() {
            enc.bit(&mut probs[i % 4], v & 1 == 1);
            enc.direct(v & 0x3FF, 10);
            gamma.encode(&mut enc, v);
        }
        let data = enc.finish();
        let mut dec = Decoder::new(&data);
        let mut probs = [Bit::default(); 4];
        let mut gamma = GammaModel::default();
        for (i, &v) in values.iter().enumerate() {
            assert_eq!(dec.bit(&mut probs[i % 4]), v & 1 == 1);
            assert_eq!(dec.direct(10), v & 0x3FF);
            assert_eq!(gamma.decode(&mut dec), Some(v));
        }
        assert!(!dec.overrun());
    }

    #[test]
    fn skewed_bits_compress() {
        let mut enc = Encoder::new(Vec::new());
        let mut p = Bit::default();
        for i in 0..80_000 {
            enc.bit(&mut p, i % 100 == 0);
        }
        // Entropy of p=0.01 is 0.081 bit: ~810 bytes; allow for adaptation noise.
        assert!(enc.finish().len() < 1400);
    }
}
