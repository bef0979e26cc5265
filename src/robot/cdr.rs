//! OMG CDR (XCDR1) as ROS 2 writes it: a 4-byte encapsulation header (`00 01` little-endian,
//! `00 00` big-endian, then two option bytes), then the fields with every primitive aligned to its
//! own size relative to the end of the header; strings are a `u32` length that counts the
//! terminating NUL, sequences a `u32` element count.
//!
//! [`Reader`] never panics on hostile bytes: every read is bounds-checked and a sequence length is
//! checked against the bytes left before anything is allocated.

use crate::error::{Error, Result};

fn bad(reason: impl Into<String>) -> Error {
    Error::Bag {
        what: "CDR message".into(),
        reason: reason.into(),
    }
}

/// A CDR decoder over one serialised message.
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

macro_rules! read_prim {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("Reads an aligned `", stringify!($ty), "`.")]
        pub fn $name(&mut self) -> Result<$ty> {
            const N: usize = std::mem::size_of::<$ty>();
            let b: [u8; N] = self
                .take_aligned(N)?
                .try_into()
                .map_err(|_| bad("short read"))?;
            Ok(if self.little {
                <$ty>::from_le_bytes(b)
            } else {
                <$ty>::from_be_bytes(b)
            })
        }
    };
}

impl<'a> Reader<'a> {
    /// Reads the encapsulation header (plain CDR, either byte order).
    pub fn new(buf: &'a [u8]) -> Result<Self> {
        if buf.len() < 4 {
            return Err(bad(format!(
                "{} bytes, shorter than the encapsulation header",
                buf.len()
            )));
        }
        let little = match (buf[0], buf[1]) {
            (0, 1) => true,
            (0, 0) => false,
            (a, b) => {
                return Err(bad(format!(
                    "encapsulation {a:02x} {b:02x} is not plain CDR (00 00 / 00 01)"
                )));
            }
        };
        Ok(Self {
            buf: &buf[4..],
            pos: 0,
            little,
        })
    }

    fn take_aligned(&mut self, n: usize) -> Result<&'a [u8]> {
        let start = self.pos.next_multiple_of(n.max(1));
        self.take_at(start, n)
    }

    fn take_at(&mut self, start: usize, n: usize) -> Result<&'a [u8]> {
        let end = start
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                bad(format!(
                    "truncated: needs {n} bytes at offset {start}, has {}",
                    self.buf.len()
                ))
            })?;
        self.pos = end;
        Ok(&self.buf[start..end])
    }

    read_prim!(u16, u16);
    read_prim!(u32, u32);
    read_prim!(i32, i32);
    read_prim!(f32, f32);
    read_prim!(f64, f64);

    /// Reads a `u8`.
    pub fn u8(&mut self) -> Result<u8> {
        Ok(self.take_aligned(1)?[0])
    }

    /// Reads a string (length with NUL, bytes, NUL); not UTF-8 is an error.
    pub fn string(&mut self) -> Result<String> {
        let n = self.u32()? as usize;
        if n == 0 {
            return Ok(String::new()); // some writers send 0 for ""
        }
        let b = self.take_at(self.pos, n)?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        String::from_utf8(b.to_vec()).map_err(|_| bad("a string is not UTF-8"))
    }

    /// Reads a `sequence<uint8>` (borrowed).
    pub fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take_at(self.pos, n)
    }

    /// Reads `n` aligned `f64`s (a fixed array, or a sequence after its count).
    pub fn f64s(&mut self, n: usize) -> Result<Vec<f64>> {
        if n.saturating_mul(8) > self.buf.len().saturating_sub(self.pos) {
            return Err(bad(format!("{n} doubles do not fit in the message")));
        }
        (0..n).map(|_| self.f64()).collect()
    }

    /// Reads a fixed `double[N]` (one bounds check for the whole array).
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N]> {
        let start = self.pos.next_multiple_of(8);
        let b = self.take_at(start, 8 * N)?;
        let mut out = [0.0; N];
        for (v, c) in out.iter_mut().zip(b.chunks_exact(8)) {
            let c: [u8; 8] = c.try_into().expect("chunks of 8");
            *v = if self.little {
                f64::from_le_bytes(c)
            } else {
                f64::from_be_bytes(c)
            };
        }
        Ok(out)
    }

    /// Steps over `n` aligned doubles (a field read past, e.g. a covariance).
    pub fn skip_f64s(&mut self, n: usize) -> Result<()> {
        let start = self.pos.next_multiple_of(8);
        self.take_at(start, n.saturating_mul(8)).map(|_| ())
    }

    /// Reads a `sequence<double>`.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>> {
        let n = self.u32()? as usize;
        self.f64s(n)
    }
}

/// A CDR encoder (little-endian), the writer's side of [`Reader`].
pub struct Writer {
    buf: Vec<u8>,
}

impl Default for Writer {
    fn default() -> Self {
        Self::new()
    }
}

impl Writer {
    /// An empty message with the little-endian CDR header.
    pub fn new() -> Self {
        Self {
            buf: vec![0, 1, 0, 0],
        }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    /// Writes a `u8`.
    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    /// Writes an aligned `u32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// Writes an aligned `i32`.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// Writes an aligned `f64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// Writes `f64`s without a count (a fixed array).
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        for &x in v {
            self.f64(x);
        }
        self
    }

    /// Writes a `sequence<double>`.
    pub fn f64_seq(&mut self, v: &[f64]) -> &mut Self {
        self.u32(v.len() as u32);
        self.f64s(v)
    }

    /// Writes a string.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// Writes a `sequence<uint8>`.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
        self
    }

    /// The serialised message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}
