//! A growable buffer whose first element sits on a 64-byte (cache-line) boundary.
//!
//! The AMX tiles load and store 64-byte rows: from a line-aligned operand each row is one cache
//! line, from a `Vec` (glibc's large blocks start 16 bytes into a page) each row straddles two,
//! and a tile load took ~3× as long (measured on the project machine: 50 vs 17.7 cycles per
//! `tdpbf16ps` with its load, an L1-resident 32×32 block product). Every operand the tiles read
//! or write lives in one of these.

use bytemuck::{Pod, Zeroable};

/// One cache line.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u8; 64]);

// SAFETY: 64 plain bytes, no padding (size = alignment = 64), every bit pattern valid.
unsafe impl Zeroable for Line {}
// SAFETY: as above.
unsafe impl Pod for Line {}

/// `len` values of `T` on whole cache lines, zero-initialised; dereferences to `[T]`.
pub struct AlignedVec<T: Pod> {
    lines: Vec<Line>,
    len: usize,
    _t: std::marker::PhantomData<T>,
}

impl<T: Pod> AlignedVec<T> {
    /// `len` zeros.
    pub fn zeroed(len: usize) -> Self {
        let mut v = Self::default();
        v.resize_zeroed(len);
        v
    }

    /// Grows or shrinks to `len` values; new values are zero, kept ones keep their value.
    pub fn resize_zeroed(&mut self, len: usize) {
        let old = self.len;
        let bytes = len * std::mem::size_of::<T>();
        self.lines.resize(bytes.div_ceil(64), Line([0; 64]));
        self.len = len;
        // A shrink leaves old values in its last line's tail.
        if len > old {
            self[old..].fill(T::zeroed());
        }
    }
}

impl<T: Pod> Default for AlignedVec<T> {
    fn default() -> Self {
        Self {
            lines: Vec::new(),
            len: 0,
            _t: std::marker::PhantomData,
        }
    }
}

impl<T: Pod> Clone for AlignedVec<T> {
    fn clone(&self) -> Self {
        Self {
            lines: self.lines.clone(),
            len: self.len,
            _t: std::marker::PhantomData,
        }
    }
}

impl<T: Pod> std::fmt::Debug for AlignedVec<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "AlignedVec<{}>[{}]",
            std::any::type_name::<T>(),
            self.len
        )
    }
}

impl<T: Pod> std::ops::Deref for AlignedVec<T> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &bytemuck::cast_slice(&self.lines)[..self.len]
    }
}

impl<T: Pod> std::ops::DerefMut for AlignedVec<T> {
    fn deref_mut(&mut self) -> &mut [T] {
        &mut bytemuck::cast_slice_mut(&mut self.lines)[..self.len]
    }
}

/// A 32×32 f32 block on whole cache lines: where the tiles store a block product.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub(crate) struct Block32(pub(crate) [f32; 1024]);

impl Block32 {
    /// Zeros.
    pub(crate) fn new() -> Self {
        Self([0.0; 1024])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aligned_on_lines_and_zeroed() {
        for len in [1usize, 7, 32, 33, 1000, 4097] {
            let mut v = AlignedVec::<u16>::zeroed(len);
            assert_eq!(v.len(), len);
            assert_eq!(v.as_ptr() as usize % 64, 0);
            assert!(v.iter().all(|&x| x == 0));
            v[len - 1] = 7;
            v.resize_zeroed(len + 40);
            assert_eq!(v[len - 1], 7);
            assert!(v[len..].iter().all(|&x| x == 0));
            assert_eq!(v.as_ptr() as usize % 64, 0);
            v[len + 39] = 9;
            v.resize_zeroed(len + 1);
            v.resize_zeroed(len + 40);
            assert_eq!(v[len + 39], 0, "a shrink and regrow reads zeros");
        }
        let f = AlignedVec::<f32>::zeroed(3);
        assert_eq!((f.len(), f.as_ptr() as usize % 64), (3, 0));
    }
}
