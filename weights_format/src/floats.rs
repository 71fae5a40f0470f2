//! IEEE 754 binary16 (`f16`) and bfloat16 (`bf16`) conversions to and from `f32`.
//!
//! Hand-written (a few dozen lines, checked exhaustively by the tests) rather than taken from
//! the `half` crate, so that the crate's only numeric code is visible and tested here.
//! Encoding rounds to nearest, ties to even; overflow goes to infinity; a NaN stays a NaN
//! (quiet, sign and the top payload bits kept). Decoding is exact.

/// Decodes an IEEE binary16 bit pattern; exact for every input, NaN payloads kept.
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h & 0x8000) << 16;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match exp {
        0 if man == 0 => sign,
        0 => {
            // A subnormal, man * 2^-24: shift the leading one into the implicit position.
            let shift = man.leading_zeros() - 21;
            sign | ((113 - shift) << 23) | (((man << shift) & 0x3ff) << 13)
        }
        0x1f => sign | 0x7f80_0000 | (man << 13),
        _ => sign | ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(bits)
}

/// Encodes to IEEE binary16, rounding to nearest with ties to even.
pub fn f32_to_f16(x: f32) -> u16 {
    let bits = x.to_bits();
    let sign = ((bits >> 16) & 0x8000) as u16;
    let exp = ((bits >> 23) & 0xff) as i32;
    let man = bits & 0x7f_ffff;
    if exp == 0xff {
        // Setting the quiet bit keeps a NaN whose payload lies in the dropped bits from
        // turning into an infinity.
        return if man == 0 {
            sign | 0x7c00
        } else {
            sign | 0x7e00 | (man >> 13) as u16
        };
    }
    let e = exp - 112; // the binary16 biased exponent
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign; // below half the smallest subnormal
        }
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32; // 14..=24
        let half = 1u32 << (shift - 1);
        let rest = m & ((1u32 << shift) - 1);
        let mut r = m >> shift;
        if rest > half || (rest == half && r & 1 == 1) {
            r += 1; // may carry into the smallest normal, which is the right answer
        }
        return sign | r as u16;
    }
    let mut h = ((e as u32) << 10) | (man >> 13);
    let rest = man & 0x1fff;
    if rest > 0x1000 || (rest == 0x1000 && h & 1 == 1) {
        h += 1; // a carry into the exponent is correct, up to infinity
    }
    sign | h as u16
}

/// Decodes a bfloat16 bit pattern (the top half of an `f32`); exact.
pub fn bf16_to_f32(b: u16) -> f32 {
    f32::from_bits(u32::from(b) << 16)
}

/// Encodes to bfloat16, rounding to nearest with ties to even.
pub fn f32_to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) as u16) | 0x0040;
    }
    // Adding 0x7fff, plus one when the kept part is odd, rounds to nearest-even; cannot
    // overflow because only NaNs lie above the largest finite pattern plus 0x8000.
    ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The value of a binary16 pattern from the standard's formula, in f64.
    fn f16_value(h: u16) -> f64 {
        let s = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
        let e = i32::from((h >> 10) & 0x1f);
        let m = f64::from(h & 0x3ff);
        match e {
            0 => s * m * 2f64.powi(-24),
            0x1f if m == 0.0 => s * f64::INFINITY,
            0x1f => f64::NAN,
            _ => s * (1.0 + m / 1024.0) * 2f64.powi(e - 15),
        }
    }

    #[test]
    fn every_f16_decodes_to_its_value_and_encodes_back() {
        for h in 0..=u16::MAX {
            let x = f16_to_f32(h);
            let want = f16_value(h);
            if want.is_nan() {
                assert!(x.is_nan(), "{h:#06x}");
                assert_eq!(
                    x.to_bits() >> 13 & 0x3ff,
                    u32::from(h & 0x3ff),
                    "payload {h:#06x}"
                );
                assert_eq!(x.is_sign_negative(), h & 0x8000 != 0);
            } else {
                assert_eq!(f64::from(x), want, "{h:#06x}");
                assert_eq!(x.is_sign_negative(), h & 0x8000 != 0, "sign {h:#06x}");
                assert_eq!(f32_to_f16(x), h, "{h:#06x}");
            }
        }
    }

    #[test]
    fn f16_rounds_to_nearest_even_between_every_pair_of_neighbours() {
        // Every positive finite pattern and its successor (the last successor is infinity,
        // so this also covers the overflow threshold 65520).
        for h in 0..0x7c00u16 {
            let lo = f64::from(f16_to_f32(h));
            // Past the largest finite value the exponent range continues to 2^16 for rounding.
            let hi = if h + 1 == 0x7c00 {
                65536.0
            } else {
                f64::from(f16_to_f32(h + 1))
            };
            let mid = (lo + hi) / 2.0;
            let mid32 = mid as f32;
            assert_eq!(f64::from(mid32), mid, "midpoint exact in f32");
            let even = if h & 1 == 0 { h } else { h + 1 };
            assert_eq!(
                f32_to_f16(mid32),
                even,
                "tie between {h:#06x} and its successor"
            );
            let below = f32::from_bits(mid32.to_bits() - 1);
            let above = f32::from_bits(mid32.to_bits() + 1);
            assert_eq!(f32_to_f16(below), h, "just below the midpoint of {h:#06x}");
            assert_eq!(
                f32_to_f16(above),
                h + 1,
                "just above the midpoint of {h:#06x}"
            );
            assert_eq!(
                f32_to_f16(-above),
                (h + 1) | 0x8000,
                "negative side of {h:#06x}"
            );
        }
    }

    #[test]
    fn f16_reference_cases() {
        assert_eq!(f32_to_f16(0.0), 0x0000);
        assert_eq!(f32_to_f16(-0.0), 0x8000);
        assert_eq!(f32_to_f16(1.0), 0x3c00);
        assert_eq!(f32_to_f16(65504.0), 0x7bff); // max
        assert_eq!(f32_to_f16(65519.99), 0x7bff);
        assert_eq!(f32_to_f16(65520.0), 0x7c00); // the tie above max rounds to infinity
        assert_eq!(f32_to_f16(f32::MAX), 0x7c00);
        assert_eq!(f32_to_f16(f32::NEG_INFINITY), 0xfc00);
        assert_eq!(f32_to_f16(2f32.powi(-24)), 0x0001); // smallest subnormal
        assert_eq!(f32_to_f16(2f32.powi(-25)), 0x0000); // tie with zero: even
        assert_eq!(f32_to_f16(1.5 * 2f32.powi(-25)), 0x0001);
        assert_eq!(f32_to_f16(1.5 * 2f32.powi(-24)), 0x0002); // tie 1|2: even
        assert_eq!(f32_to_f16(2f32.powi(-14)), 0x0400); // smallest normal
        assert_eq!(f32_to_f16(f32::from_bits(1)), 0x0000); // f32 subnormal
        assert_eq!(f32_to_f16(1.0 + 2f32.powi(-11)), 0x3c00); // tie: even
        assert_eq!(f32_to_f16(1.0 + 3.0 * 2f32.powi(-11)), 0x3c02); // tie: even
                                                                    // A signalling NaN whose payload lies only in the dropped bits stays a NaN.
        let nan = f32_to_f16(f32::from_bits(0x7f80_0001));
        assert_eq!(nan & 0x7c00, 0x7c00);
        assert_ne!(nan & 0x3ff, 0);
        assert_eq!(f32_to_f16(f32::from_bits(0xffc0_0000)), 0xfe00);
    }

    #[test]
    fn bf16_reference_cases() {
        assert_eq!(f32_to_bf16(0.0), 0x0000);
        assert_eq!(f32_to_bf16(-0.0), 0x8000);
        assert_eq!(f32_to_bf16(1.0), 0x3f80);
        assert_eq!(f32_to_bf16(f32::from_bits(0x3f80_8000)), 0x3f80); // tie: even
        assert_eq!(f32_to_bf16(f32::from_bits(0x3f81_8000)), 0x3f82); // tie: even
        assert_eq!(f32_to_bf16(f32::from_bits(0x3f80_8001)), 0x3f81);
        assert_eq!(f32_to_bf16(f32::from_bits(0x3f80_7fff)), 0x3f80);
        assert_eq!(f32_to_bf16(f32::MAX), 0x7f80); // rounds past the largest bf16
        assert_eq!(f32_to_bf16(f32::from_bits(0x7f7f_7fff)), 0x7f7f); // largest bf16
        assert_eq!(f32_to_bf16(f32::INFINITY), 0x7f80);
        assert_eq!(f32_to_bf16(f32::from_bits(1)), 0x0000); // tiny subnormal
        assert_eq!(f32_to_bf16(f32::from_bits(0x0001_8000)), 0x0002); // subnormal tie
        let nan = f32_to_bf16(f32::from_bits(0x7f80_0001));
        assert!(bf16_to_f32(nan).is_nan());
        assert_eq!(f32_to_bf16(f32::from_bits(0xffc1_2345)), 0xffc1);
    }

    #[test]
    fn every_bf16_round_trips() {
        for b in 0..=u16::MAX {
            let x = bf16_to_f32(b);
            assert_eq!(x.to_bits(), u32::from(b) << 16);
            if !x.is_nan() {
                assert_eq!(f32_to_bf16(x), b, "{b:#06x}");
            }
        }
    }
}
