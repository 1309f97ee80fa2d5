//! Bit streams of Rice-coded integers for the compressed container
//! ([`crate::compress`]).
//!
//! A non-negative integer `z` with Rice parameter `k` (Rice 1979, *Some
//! practical universal noiseless coding techniques*; the residual coder of
//! FLAC and lossless JPEG) is its quotient `z >> k` in unary (that many 1
//! bits, then a 0) followed by its `k` low bits, so values near `2^k` take
//! about `k + 2` bits. Quotients of [`ESCAPE`] or more are written as
//! [`ESCAPE`] 1 bits, 6 bits `L − 1` and the `L`-bit value instead, which
//! bounds every code at 86 bits. Signed integers go through the zigzag map
//! `0, −1, 1, −2, … → 0, 1, 2, 3, …`. Bits are written least significant
//! first within each byte.

use crate::{Error, Result};

/// Unary quotients from this length on switch to the explicit-length code.
pub(crate) const ESCAPE: u64 = 16;

/// The zigzag map of a signed integer.
pub(crate) fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

/// The inverse of [`zigzag`].
pub(crate) fn unzigzag(z: u64) -> i64 {
    (z >> 1) as i64 ^ -((z & 1) as i64)
}

/// Bits the Rice code of `z` takes with parameter `k`.
pub(crate) fn rice_bits(z: u64, k: u32) -> u64 {
    let q = z >> k;
    if q < ESCAPE {
        q + 1 + k as u64
    } else {
        ESCAPE + 6 + wide_len(z) as u64
    }
}

/// Bit length of `z`, at least 1.
fn wide_len(z: u64) -> u32 {
    (64 - z.leading_zeros()).max(1)
}

/// The Rice parameter in `0..=62` that codes `values` in the fewest bits:
/// a descent from `log2(ln 2 · mean)` (the optimum of a geometric source)
/// over the exact cost, which is convex in `k` away from the escapes
/// (each step up adds one bit per value and removes half the quotients).
pub(crate) fn best_rice_parameter(values: &[u64]) -> u32 {
    if values.is_empty() {
        return 0;
    }
    let mean = values.iter().map(|&z| z as f64).sum::<f64>() / values.len() as f64;
    let mut k = (mean * std::f64::consts::LN_2)
        .max(1.0)
        .log2()
        .floor()
        .min(62.0) as u32;
    let cost = |k: u32| values.iter().map(|&z| rice_bits(z, k)).sum::<u64>();
    let mut best = cost(k);
    while k > 0 {
        let c = cost(k - 1);
        if c >= best {
            break;
        }
        (k, best) = (k - 1, c);
    }
    while k < 62 {
        let c = cost(k + 1);
        if c >= best {
            break;
        }
        (k, best) = (k + 1, c);
    }
    k
}

/// Appends bits to a byte vector.
#[derive(Default)]
pub(crate) struct BitWriter {
    bytes: Vec<u8>,
    acc: u64,
    filled: u32,
}

impl BitWriter {
    /// Writes the low `count` (≤ 57) bits of `value`.
    fn put(&mut self, value: u64, count: u32) {
        debug_assert!(count <= 57);
        let value = if count == 0 {
            0
        } else {
            value & (u64::MAX >> (64 - count))
        };
        self.acc |= value << self.filled;
        self.filled += count;
        while self.filled >= 8 {
            self.bytes.push(self.acc as u8);
            self.acc >>= 8;
            self.filled -= 8;
        }
    }

    /// Writes up to 64 bits of `value`.
    pub(crate) fn bits(&mut self, value: u64, count: u32) {
        if count > 32 {
            self.put(value, 32);
            self.put(value >> 32, count - 32);
        } else {
            self.put(value, count);
        }
    }

    /// Writes `z` with Rice parameter `k`.
    pub(crate) fn rice(&mut self, z: u64, k: u32) {
        let q = z >> k;
        if q < ESCAPE {
            self.put((1 << q) - 1, q as u32 + 1);
            self.bits(z, k);
        } else {
            self.put((1 << ESCAPE) - 1, ESCAPE as u32);
            self.wide(z);
        }
    }

    /// Writes `z` as 6 bits `L − 1` and its `L` significant bits.
    pub(crate) fn wide(&mut self, z: u64) {
        let len = wide_len(z);
        self.put(len as u64 - 1, 6);
        self.bits(z, len);
    }

    /// The bytes written, the last one padded with zero bits.
    pub(crate) fn finish(mut self) -> Vec<u8> {
        if self.filled > 0 {
            self.bytes.push(self.acc as u8);
        }
        self.bytes
    }
}

/// Reads what [`BitWriter`] wrote; reading past the end is
/// [`Error::Corrupt`] at the byte offset `base + position`.
pub(crate) struct BitReader<'a> {
    bytes: &'a [u8],
    base: usize,
    bit: usize,
}

impl<'a> BitReader<'a> {
    /// Reads `bytes`, which start at byte `base` of the container.
    pub(crate) fn new(bytes: &'a [u8], base: usize) -> Self {
        BitReader {
            bytes,
            base,
            bit: 0,
        }
    }

    /// Byte offset of the next bit in the container.
    pub(crate) fn offset(&self) -> usize {
        self.base + self.bit / 8
    }

    fn one(&mut self, what: &str) -> Result<u64> {
        let Some(&b) = self.bytes.get(self.bit / 8) else {
            return Err(Error::Corrupt {
                offset: self.offset(),
                message: format!("{what} run past the end of their bit stream"),
            });
        };
        let v = (b >> (self.bit % 8)) & 1;
        self.bit += 1;
        Ok(v as u64)
    }

    /// Reads `count` (≤ 64) bits.
    pub(crate) fn bits(&mut self, count: u32, what: &str) -> Result<u64> {
        let mut v = 0;
        for i in 0..count {
            v |= self.one(what)? << i;
        }
        Ok(v)
    }

    /// Reads a Rice code with parameter `k`.
    pub(crate) fn rice(&mut self, k: u32, what: &str) -> Result<u64> {
        let mut q = 0;
        while q < ESCAPE && self.one(what)? == 1 {
            q += 1;
        }
        if q == ESCAPE {
            return self.wide(what);
        }
        Ok((q << k) | self.bits(k, what)?)
    }

    /// Reads a [`BitWriter::wide`] value.
    pub(crate) fn wide(&mut self, what: &str) -> Result<u64> {
        let len = self.bits(6, what)? as u32 + 1;
        self.bits(len, what)
    }

    /// Errors unless only the zero padding of the last byte is left.
    pub(crate) fn finish(&self, what: &str) -> Result<()> {
        let used = self.bit.div_ceil(8);
        let padding_clean = self.bit % 8 == 0 || self.bytes[self.bit / 8] >> (self.bit % 8) == 0;
        if used != self.bytes.len() || !padding_clean {
            return Err(Error::Corrupt {
                offset: self.offset(),
                message: format!("bits left after the {what}"),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rice_codes_round_trip_including_escapes() {
        let values: Vec<u64> = (0..2000u64)
            .map(|i| (i * 2_654_435_761) % (1 << (i % 60)))
            .chain([0, 1, u64::MAX, 1 << 63, (1 << 20) - 1])
            .collect();
        for k in [0, 1, 5, 17, 40, 62] {
            let mut w = BitWriter::default();
            let mut bits = 0;
            for &z in &values {
                w.rice(z, k);
                bits += rice_bits(z, k);
            }
            w.wide(12345);
            let bytes = w.finish();
            assert_eq!(bytes.len() as u64, (bits + 6 + 14).div_ceil(8));
            let mut r = BitReader::new(&bytes, 0);
            for &z in &values {
                assert_eq!(r.rice(k, "values").unwrap(), z);
            }
            assert_eq!(r.wide("values").unwrap(), 12345);
            r.finish("values").unwrap();
            // One byte short: an error, not a panic.
            let mut r = BitReader::new(&bytes[..bytes.len() - 1], 0);
            let all: Result<Vec<u64>> = values.iter().map(|_| r.rice(k, "values")).collect();
            assert!(all.and_then(|_| r.wide("values")).is_err());
        }
    }

    #[test]
    fn zigzag_is_a_bijection_at_the_ends() {
        for v in [0, -1, 1, i64::MIN, i64::MAX, -123_456_789] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
        assert_eq!(zigzag(-1), 1);
        assert_eq!(zigzag(1), 2);
    }

    #[test]
    fn the_chosen_parameter_is_no_worse_than_its_neighbours() {
        let values: Vec<u64> = (0..500u64).map(|i| (i * 7919) % 300).collect();
        let k = best_rice_parameter(&values);
        let cost = |k: u32| values.iter().map(|&z| rice_bits(z, k)).sum::<u64>();
        for other in 0..20 {
            assert!(cost(k) <= cost(other), "k {k} vs {other}");
        }
    }
}
