//! TUM timestamps ("1305031229.528748", seconds) as exact integer nanoseconds.
//!
//! Parsing through `f64` would lose the last digits of a 10-digit epoch, and a
//! re-written dump would then no longer associate the same way.

/// Parses decimal seconds into nanoseconds without going through floating point.
pub fn parse_seconds_ns(text: &str) -> Option<u64> {
    let (int, frac) = match text.split_once('.') {
        Some((i, f)) => (i, f),
        None => (text, ""),
    };
    if int.is_empty() || !int.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    if frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = int.parse().ok()?;
    let mut nanos: u64 = 0;
    for (i, b) in frac.bytes().enumerate() {
        nanos += u64::from(b - b'0') * 10u64.pow(8 - i as u32);
    }
    secs.checked_mul(1_000_000_000)?.checked_add(nanos)
}

/// Formats nanoseconds as TUM does (6 decimals), or with 9 when sub-microsecond
/// digits are present, so that `parse_seconds_ns(format_seconds(t)) == t`.
pub fn format_seconds(stamp_ns: u64) -> String {
    let secs = stamp_ns / 1_000_000_000;
    let nanos = stamp_ns % 1_000_000_000;
    if nanos.is_multiple_of(1000) {
        format!("{secs}.{:06}", nanos / 1000)
    } else {
        format!("{secs}.{nanos:09}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_tum_stamps_exactly() {
        assert_eq!(
            parse_seconds_ns("1305031229.528748"),
            Some(1_305_031_229_528_748_000)
        );
        assert_eq!(parse_seconds_ns("0.066667"), Some(66_667_000));
        assert_eq!(parse_seconds_ns("12"), Some(12_000_000_000));
        assert_eq!(
            parse_seconds_ns("1305031228.5331"),
            Some(1_305_031_228_533_100_000)
        );
        for bad in ["", ".5", "1.2.3", "-1.0", "1e9", "1.0000000001", "abc"] {
            assert_eq!(parse_seconds_ns(bad), None, "{bad}");
        }
    }

    #[test]
    fn format_round_trips() {
        for t in [
            0,
            66_667_000,
            1_305_031_229_528_748_000,
            1_305_031_229_528_748_123,
        ] {
            assert_eq!(parse_seconds_ns(&format_seconds(t)), Some(t));
        }
        assert_eq!(
            format_seconds(1_305_031_229_528_748_000),
            "1305031229.528748"
        );
    }
}
