use super::*;

/// A grid with smooth regions of repeated codes, like a VQ encoder's.
fn grid(w: u16, h: u16, bits: u8, shift: u16) -> CodewordGrid {
    let mask = (1u32 << bits) - 1;
    let indices = (0..usize::from(w) * usize::from(h))
        .map(|i| {
            let (x, y) = ((i % usize::from(w)) as u16, (i / usize::from(w)) as u16);
            let region = u32::from((x + shift) / 4) * 7 + u32::from(y / 3) * 13;
            ((region.wrapping_mul(2_654_435_761) >> 7) & mask) as u16
        })
        .collect();
    CodewordGrid::new(w, h, bits, indices).expect("grid")
}

#[test]
fn intra_and_temporal_grids_round_trip_and_shrink() {
    for bits in [1u8, 3, 8, 10, 16] {
        let a = grid(40, 30, bits, 0);
        let b = grid(40, 30, bits, 1);
        let intra = encode(&a, None);
        let inter = encode(&b, Some(&a));
        assert_eq!(is_temporal(&intra), Some(false));
        assert_eq!(is_temporal(&inter), Some(true));
        let shape = (40, 30, bits);
        assert_eq!(decode(&intra, shape, None).expect("intra"), a);
        assert_eq!(decode(&inter, shape, Some(&a)).expect("inter"), b);
        let packed = a.pack().len();
        assert!(
            intra.len() < packed,
            "bits {bits}: {} vs {packed}",
            intra.len()
        );
        if bits >= 8 {
            assert!(
                inter.len() < intra.len(),
                "bits {bits}: {} vs {}",
                inter.len(),
                intra.len()
            );
        }
    }
}

#[test]
fn a_temporal_grid_without_its_reference_is_refused() {
    let (a, b) = (grid(8, 6, 8, 0), grid(8, 6, 8, 1));
    let inter = encode(&b, Some(&a));
    assert_eq!(
        decode(&inter, (8, 6, 8), None),
        Err(CodewordRcError::ReferenceLost)
    );
    // A reference of another shape is no reference.
    let other = grid(6, 8, 8, 0);
    assert_eq!(
        decode(&inter, (8, 6, 8), Some(&other)),
        Err(CodewordRcError::ReferenceLost)
    );
}

#[test]
fn another_shape_or_a_short_payload_is_refused() {
    let a = grid(8, 6, 8, 0);
    let data = encode(&a, None);
    assert!(matches!(
        decode(&data, (8, 6, 7), None),
        Err(CodewordRcError::Shape { .. })
    ));
    assert!(matches!(
        decode(&data[..3], (8, 6, 8), None),
        Err(CodewordRcError::NoHeader(3))
    ));
    let big = grid(40, 30, 16, 0);
    let data = encode(&big, None);
    let cut = &data[..RC_HEADER_BYTES + 4];
    assert!(matches!(
        decode(cut, (40, 30, 16), None),
        Err(CodewordRcError::Truncated(_))
    ));
}

#[test]
fn any_bytes_give_a_grid_or_an_error() {
    let a = grid(16, 12, 8, 0);
    let good = encode(&grid(16, 12, 8, 2), Some(&a));
    let mut rng = 0x1234_5678_u32;
    for round in 0..500 {
        let mut data = good.clone();
        for _ in 0..(1 + round % 5) {
            rng ^= rng << 13;
            rng ^= rng >> 17;
            rng ^= rng << 5;
            let i = rng as usize % data.len();
            data[i] ^= 1 << (rng % 8);
        }
        if let Ok(g) = decode(&data, (16, 12, 8), Some(&a)) {
            assert_eq!(g.indices.len(), 16 * 12);
            assert!(g.validate().is_ok());
        }
    }
}

#[test]
fn a_stream_keyframes_on_its_interval_and_on_request() {
    let mut enc = GridStreamEncoder::new(3);
    let grids: Vec<_> = (0..8).map(|i| grid(16, 12, 8, i)).collect();
    let mut temporal = Vec::new();
    let mut coded = Vec::new();
    for (i, g) in grids.iter().enumerate() {
        if i == 5 {
            enc.request_keyframe();
        }
        let d = enc.encode(g.clone());
        temporal.push(is_temporal(&d) == Some(true));
        coded.push(d);
    }
    assert_eq!(
        temporal,
        [false, true, true, false, true, false, true, true]
    );
    let mut dec = GridStreamDecoder::default();
    for (i, d) in coded.iter().enumerate() {
        assert_eq!(
            &dec.decode(d, (16, 12, 8), i as u64 + 1).expect("decodes"),
            &grids[i]
        );
    }
    // Frame 3 lost: 5 refers to 4, which was not decoded; 6 is intra again.
    let mut dec = GridStreamDecoder::default();
    dec.decode(&coded[0], (16, 12, 8), 1).expect("1");
    dec.decode(&coded[1], (16, 12, 8), 2).expect("2");
    let err = dec.decode(&coded[4], (16, 12, 8), 5).unwrap_err();
    assert_eq!(
        err,
        GridStreamError::ReferenceLost {
            sequence: 5,
            needed: 4
        }
    );
    assert_eq!(
        dec.decode(&coded[5], (16, 12, 8), 6).expect("intra"),
        grids[5]
    );
    // A re-sent frame (after a RETRY) gives its grid again; the chain holds.
    assert_eq!(
        dec.decode(&coded[5], (16, 12, 8), 6).expect("again"),
        grids[5]
    );
    assert_eq!(
        dec.decode(&coded[6], (16, 12, 8), 7).expect("next"),
        grids[6]
    );
    // The plain packed format still decodes, and references nothing.
    assert_eq!(
        dec.decode(&grids[0].pack(), (16, 12, 8), 9)
            .expect("packed"),
        grids[0]
    );
}

#[test]
fn a_stream_carries_its_contexts_and_only_an_in_order_decoder_has_them() {
    // Sparse changes, as rate-aware choice leaves: frame i moves a few cells.
    let base = grid(40, 30, 8, 0);
    let grids: Vec<CodewordGrid> = (0..6u16)
        .map(|i| {
            let mut g = base.clone();
            for c in 0..20 {
                let cell = (usize::from(i) * 97 + c * 53) % g.indices.len();
                g.indices[cell] = (i * 31 + c as u16 * 7) % 256;
            }
            g
        })
        .collect();
    let mut enc = GridStreamEncoder::new(0);
    let coded: Vec<Vec<u8>> = grids.iter().map(|g| enc.encode(g.clone())).collect();
    assert_eq!(coded[0][6], 0, "intra: fresh contexts");
    assert!(coded[1..]
        .iter()
        .all(|d| d[6] == FLAG_TEMPORAL | FLAG_SUCCESSORS | FLAG_CARRIED));
    let mut dec = GridStreamDecoder::default();
    for (i, d) in coded.iter().enumerate() {
        assert_eq!(dec.decode(d, (40, 30, 8), i as u64 + 1).unwrap(), grids[i]);
    }
    // Carrying pays: the same frames each coded with fresh contexts cost more.
    let fresh: usize = (1..grids.len())
        .map(|i| encode(&grids[i], Some(&grids[i - 1])).len())
        .sum();
    let carried: usize = coded[1..].iter().map(Vec::len).sum();
    assert!(carried < fresh, "carried {carried} B, fresh {fresh} B");
    // Without the reference's contexts (decoded alone) it is refused, not misread.
    assert_eq!(
        decode(&coded[2], (40, 30, 8), Some(&grids[1])),
        Err(CodewordRcError::ContextsLost)
    );
    // "Carried" on an intra grid is a malformed header.
    let mut bad = coded[0].clone();
    bad[6] = FLAG_CARRIED;
    assert_eq!(
        decode(&bad, (40, 30, 8), None),
        Err(CodewordRcError::Flags(FLAG_CARRIED))
    );
    bad[6] = FLAG_SUCCESSORS;
    assert_eq!(
        decode(&bad, (40, 30, 8), None),
        Err(CodewordRcError::Flags(FLAG_SUCCESSORS))
    );
}

#[test]
fn a_change_back_and_forth_is_cheap_once_its_successor_is_known() {
    // Every 5th cell flips between two codes from frame to frame, as a VQ
    // code at the edge of two does.
    let base = grid(40, 30, 8, 0);
    let flipped = |i: usize| {
        let mut g = base.clone();
        for (c, v) in g.indices.iter_mut().enumerate() {
            if c % 5 == 0 && i % 2 == 1 {
                *v = (*v + 1 + (c as u16 % 7) * 17) % 256;
            }
        }
        g
    };
    let grids: Vec<CodewordGrid> = (0..5).map(flipped).collect();
    let mut enc = GridStreamEncoder::new(0);
    let coded: Vec<Vec<u8>> = grids.iter().map(|g| enc.encode(g.clone())).collect();
    let mut dec = GridStreamDecoder::default();
    for (i, d) in coded.iter().enumerate() {
        assert_eq!(dec.decode(d, (40, 30, 8), i as u64 + 1).unwrap(), grids[i]);
    }
    // Frames 1 and 2 send each change as a literal; 3 and 4 find it among the
    // successors of the code it replaces.
    let (first, again) = (coded[1].len(), coded[3].len());
    assert!(again * 2 < first, "{again} B, the first time {first} B");
}

#[test]
fn grids_from_before_successors_decode_as_they_did() {
    // A stream of 12x6 grids from the coder before FLAG_SUCCESSORS (intra,
    // then two carried temporal grids: flags 3).
    let coded: [&[u8]; 3] = [
        &[
            2, 8, 12, 0, 6, 0, 0, 0, 0, 0, 0, 228, 117, 28, 199, 213, 149, 73, 243, 181, 49, 144,
            212, 182, 53, 152, 227, 95, 63,
        ],
        &[
            2, 8, 12, 0, 6, 0, 3, 1, 0, 0, 242, 220, 164, 0, 106, 211, 67, 196, 132, 255, 194,
        ],
        &[
            2, 8, 12, 0, 6, 0, 3, 1, 0, 0, 250, 38, 95, 65, 167, 160, 111, 223, 165,
        ],
    ];
    let mut dec = GridStreamDecoder::default();
    for (i, d) in coded.iter().enumerate() {
        let mut g = grid(12, 6, 8, i as u16);
        g.indices[5 + i] = 3 * i as u16;
        assert_eq!(dec.decode(d, (12, 6, 8), i as u64 + 1).unwrap(), g);
    }
}
