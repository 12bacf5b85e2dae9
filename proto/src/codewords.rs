//! The learned colour codec's payload (`ColorPayload.data` for
//! `COLOR_CODEC_LEARNED_VQ`): a grid of vector-quantization codeword indices,
//! bit-packed. This is format 1; the edge sends format 2, the same grid
//! entropy-coded (`semlink_rgbd::color::codeword_rc`), and the cloud reads both.
//!
//! Layout, all integers little-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 0 | format version, [`FORMAT_VERSION`] |
//! | 1 | bits per index, 1..=16 |
//! | 2..4 | grid width (u16) |
//! | 4..6 | grid height (u16) |
//! | 6.. | `width * height` indices, row-major, each `bits` wide, LSB first |
//!
//! Index `i` occupies stream bits `i * bits .. (i + 1) * bits`, least
//! significant bit first; stream bit `j` is bit `j % 8` of body byte `j / 8`.
//! The body is exactly `ceil(width * height * bits / 8)` bytes; the unused high
//! bits of its last byte are written as zero and ignored when read (a noisy
//! channel may flip them).

/// The version byte [`CodewordGrid::pack`] writes and [`CodewordGrid::unpack`] accepts.
pub const FORMAT_VERSION: u8 = 1;

/// Bytes before the packed indices.
pub const HEADER_BYTES: usize = 6;

/// Widest index: codebooks hold at most 65 536 entries.
pub const MAX_BITS: u8 = 16;

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CodewordError {
    #[error("codeword payload of {0} bytes is shorter than its {HEADER_BYTES}-byte header")]
    NoHeader(usize),
    #[error("codeword payload format version {found}, this build reads {FORMAT_VERSION}")]
    Version { found: u8 },
    #[error("codeword payload claims {0} bits per index, expected 1..={MAX_BITS}")]
    Bits(u8),
    #[error("codeword grid {width}x{height} has no cells")]
    EmptyGrid { width: u16, height: u16 },
    #[error("codeword payload truncated: {width}x{height} indices of {bits} bits need {expected} bytes after the header, found {found}")]
    Truncated {
        width: u16,
        height: u16,
        bits: u8,
        expected: u64,
        found: usize,
    },
    #[error("codeword payload oversized: {width}x{height} indices of {bits} bits need {expected} bytes after the header, found {found}")]
    Oversized {
        width: u16,
        height: u16,
        bits: u8,
        expected: u64,
        found: usize,
    },
    #[error("codeword grid {width}x{height} needs {expected} indices, found {found}")]
    Count {
        width: u16,
        height: u16,
        expected: usize,
        found: usize,
    },
    #[error("codeword index {index} at cell {cell} does not fit in {bits} bits")]
    IndexRange { cell: usize, index: u16, bits: u8 },
}

/// Bits per index for a codebook of `codebook_size` entries: `ceil(log2 k)`,
/// at least 1. Above 65 536 entries it is more than [`MAX_BITS`], which
/// [`CodewordGrid::new`] refuses.
pub fn bits_for(codebook_size: usize) -> u8 {
    if codebook_size <= 2 {
        return 1;
    }
    // ceil(log2 k) = number of bits of k - 1.
    (usize::BITS - (codebook_size - 1).leading_zeros()) as u8
}

/// One frame's codeword indices on the encoder's output grid, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CodewordGrid {
    pub width: u16,
    pub height: u16,
    pub bits: u8,
    pub indices: Vec<u16>,
}

impl CodewordGrid {
    /// A checked grid: `width * height` indices, each below `2^bits`.
    pub fn new(
        width: u16,
        height: u16,
        bits: u8,
        indices: Vec<u16>,
    ) -> Result<Self, CodewordError> {
        let grid = Self {
            width,
            height,
            bits,
            indices,
        };
        grid.validate()?;
        Ok(grid)
    }

    /// Grid cells: `width * height`.
    pub fn cells(&self) -> usize {
        usize::from(self.width) * usize::from(self.height)
    }

    pub fn validate(&self) -> Result<(), CodewordError> {
        if !(1..=MAX_BITS).contains(&self.bits) {
            return Err(CodewordError::Bits(self.bits));
        }
        if self.cells() == 0 {
            return Err(CodewordError::EmptyGrid {
                width: self.width,
                height: self.height,
            });
        }
        if self.indices.len() != self.cells() {
            return Err(CodewordError::Count {
                width: self.width,
                height: self.height,
                expected: self.cells(),
                found: self.indices.len(),
            });
        }
        let limit = 1u32 << self.bits;
        if let Some((cell, &index)) = self
            .indices
            .iter()
            .enumerate()
            .find(|(_, &i)| u32::from(i) >= limit)
        {
            return Err(CodewordError::IndexRange {
                cell,
                index,
                bits: self.bits,
            });
        }
        Ok(())
    }

    /// Body bytes for `cells` indices of `bits` bits.
    fn body_len(cells: u64, bits: u8) -> u64 {
        (cells * u64::from(bits)).div_ceil(8)
    }

    /// Header then the indices, LSB-first. Bits above `bits` in an index are
    /// dropped (a grid that passes [`validate`](Self::validate) has none); a
    /// grid that fails it packs into bytes that [`unpack`](Self::unpack) refuses.
    pub fn pack(&self) -> Vec<u8> {
        let bits = self.bits.min(MAX_BITS);
        let body = Self::body_len(self.indices.len() as u64, bits) as usize;
        let mut out = Vec::with_capacity(HEADER_BYTES + body);
        out.push(FORMAT_VERSION);
        out.push(self.bits);
        out.extend_from_slice(&self.width.to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        let mask = (1u32 << bits) - 1;
        let mut acc: u32 = 0;
        let mut filled: u8 = 0;
        for &index in &self.indices {
            acc |= (u32::from(index) & mask) << filled;
            filled += bits;
            while filled >= 8 {
                out.push(acc as u8);
                acc >>= 8;
                filled -= 8;
            }
        }
        if filled > 0 {
            out.push(acc as u8);
        }
        out
    }

    /// Reads what [`pack`](Self::pack) wrote. Refuses a short or long payload,
    /// another format version, a bit width outside 1..=16 and an empty grid;
    /// never panics, and allocates no more than the payload's size implies.
    pub fn unpack(data: &[u8]) -> Result<Self, CodewordError> {
        if data.len() < HEADER_BYTES {
            return Err(CodewordError::NoHeader(data.len()));
        }
        let (header, body) = data.split_at(HEADER_BYTES);
        if header[0] != FORMAT_VERSION {
            return Err(CodewordError::Version { found: header[0] });
        }
        let bits = header[1];
        if !(1..=MAX_BITS).contains(&bits) {
            return Err(CodewordError::Bits(bits));
        }
        let width = u16::from_le_bytes([header[2], header[3]]);
        let height = u16::from_le_bytes([header[4], header[5]]);
        let cells = u64::from(width) * u64::from(height);
        if cells == 0 {
            return Err(CodewordError::EmptyGrid { width, height });
        }
        let expected = Self::body_len(cells, bits);
        let found = body.len();
        if (found as u64) < expected {
            return Err(CodewordError::Truncated {
                width,
                height,
                bits,
                expected,
                found,
            });
        }
        if found as u64 > expected {
            return Err(CodewordError::Oversized {
                width,
                height,
                bits,
                expected,
                found,
            });
        }
        // cells * bits <= 8 * body.len(): bounded by the input.
        let cells = cells as usize;
        let mask = (1u32 << bits) - 1;
        let mut indices = Vec::with_capacity(cells);
        let mut acc: u32 = 0;
        let mut have: u8 = 0;
        let mut bytes = body.iter();
        while indices.len() < cells {
            while have < bits {
                // The length check above guarantees enough bytes.
                let Some(&b) = bytes.next() else {
                    return Err(CodewordError::Truncated {
                        width,
                        height,
                        bits,
                        expected,
                        found,
                    });
                };
                acc |= u32::from(b) << have;
                have += 8;
            }
            indices.push((acc & mask) as u16);
            acc >>= bits;
            have -= bits;
        }
        Ok(Self {
            width,
            height,
            bits,
            indices,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift64*: deterministic bytes without a dependency.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
    }

    fn grid(rng: &mut Rng, width: u16, height: u16, bits: u8) -> CodewordGrid {
        let n = usize::from(width) * usize::from(height);
        let mask = (1u64 << bits) - 1;
        let indices = (0..n).map(|_| (rng.next() & mask) as u16).collect();
        CodewordGrid::new(width, height, bits, indices).expect("valid grid")
    }

    #[test]
    fn bits_for_is_ceil_log2_at_least_one() {
        let cases = [
            (0, 1),
            (1, 1),
            (2, 1),
            (3, 2),
            (4, 2),
            (5, 3),
            (255, 8),
            (256, 8),
            (257, 9),
            (1000, 10),
            (65535, 16),
            (65536, 16),
            (65537, 17),
        ];
        for (k, bits) in cases {
            assert_eq!(bits_for(k), bits, "k = {k}");
        }
    }

    #[test]
    fn round_trips_every_width_and_odd_counts() {
        let mut rng = Rng(0x5eed);
        for bits in 1..=MAX_BITS {
            for (w, h) in [(1, 1), (3, 1), (5, 7), (13, 3), (40, 30), (7, 11)] {
                let g = grid(&mut rng, w, h, bits);
                let packed = g.pack();
                let n = u64::from(w) * u64::from(h);
                assert_eq!(
                    packed.len() as u64,
                    HEADER_BYTES as u64 + (n * u64::from(bits)).div_ceil(8)
                );
                assert_eq!(
                    CodewordGrid::unpack(&packed).expect("unpack"),
                    g,
                    "bits {bits}, {w}x{h}"
                );
            }
        }
    }

    #[test]
    fn layout_is_lsb_first_after_a_little_endian_header() {
        let g = CodewordGrid::new(3, 1, 3, vec![0b101, 0b011, 0b110]).expect("grid");
        // 101 | 011 << 3 | 110 << 6 = 0b1_1001_1101 → 0x9d, 0x01.
        assert_eq!(g.pack(), vec![FORMAT_VERSION, 3, 3, 0, 1, 0, 0x9d, 0x01]);
        let g = CodewordGrid::new(258, 1, 16, vec![0xabcd; 258]).expect("grid");
        assert_eq!(
            &g.pack()[..8],
            &[FORMAT_VERSION, 16, 2, 1, 1, 0, 0xcd, 0xab]
        );
    }

    #[test]
    fn refuses_bad_headers_and_lengths() {
        let mut rng = Rng(7);
        let packed = grid(&mut rng, 5, 3, 9).pack();
        assert!(matches!(
            CodewordGrid::unpack(&packed[..3]),
            Err(CodewordError::NoHeader(3))
        ));
        assert!(matches!(
            CodewordGrid::unpack(&packed[..packed.len() - 1]),
            Err(CodewordError::Truncated { .. })
        ));
        let mut long = packed.clone();
        long.push(0);
        assert!(matches!(
            CodewordGrid::unpack(&long),
            Err(CodewordError::Oversized { .. })
        ));
        let mut v = packed.clone();
        v[0] = 2;
        assert_eq!(
            CodewordGrid::unpack(&v),
            Err(CodewordError::Version { found: 2 })
        );
        for bad in [0, 17, 255] {
            let mut b = packed.clone();
            b[1] = bad;
            assert_eq!(CodewordGrid::unpack(&b), Err(CodewordError::Bits(bad)));
        }
        let mut empty = packed.clone();
        empty[2] = 0;
        empty[3] = 0;
        assert!(matches!(
            CodewordGrid::unpack(&empty),
            Err(CodewordError::EmptyGrid { .. })
        ));
        // A huge claimed grid with a tiny body: refused before any allocation.
        let huge = [FORMAT_VERSION, 16, 0xff, 0xff, 0xff, 0xff, 1, 2, 3];
        assert!(matches!(
            CodewordGrid::unpack(&huge),
            Err(CodewordError::Truncated { .. })
        ));
    }

    #[test]
    fn new_checks_counts_and_ranges() {
        assert!(matches!(
            CodewordGrid::new(2, 2, 4, vec![1, 2, 3]),
            Err(CodewordError::Count { .. })
        ));
        assert_eq!(
            CodewordGrid::new(2, 1, 4, vec![1, 16]),
            Err(CodewordError::IndexRange {
                cell: 1,
                index: 16,
                bits: 4
            })
        );
        assert_eq!(
            CodewordGrid::new(1, 1, 0, vec![0]),
            Err(CodewordError::Bits(0))
        );
    }

    #[test]
    fn never_panics_on_random_or_truncated_bytes() {
        let mut rng = Rng(0xdead_beef);
        for _ in 0..20_000 {
            let len = (rng.next() % 64) as usize;
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            // Half the time a plausible header, so the body paths run too.
            if len >= HEADER_BYTES && rng.next().is_multiple_of(2) {
                bytes[0] = FORMAT_VERSION;
                bytes[1] = 1 + (bytes[1] % MAX_BITS);
                bytes[3] = 0;
                bytes[5] = 0;
            }
            if let Ok(g) = CodewordGrid::unpack(&bytes) {
                g.validate().expect("an unpacked grid is valid");
            }
        }
        // Every prefix of a good payload.
        let packed = grid(&mut rng, 17, 9, 11).pack();
        for cut in 0..packed.len() {
            assert!(
                CodewordGrid::unpack(&packed[..cut]).is_err(),
                "prefix {cut}"
            );
        }
    }

    #[test]
    fn flipped_padding_bits_are_ignored() {
        let g = CodewordGrid::new(3, 1, 3, vec![1, 2, 3]).expect("grid");
        let mut packed = g.pack();
        let last = packed.len() - 1;
        packed[last] |= 0xfe;
        assert_eq!(CodewordGrid::unpack(&packed).expect("unpack"), g);
    }
}
