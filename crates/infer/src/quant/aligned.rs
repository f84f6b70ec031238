//! Byte buffers that start on a 64-byte boundary, for AMX tiles.
//!
//! A tile row that straddles two cache lines makes `tileloadd` several
//! times slower: on this project's Xeon, 16 bytes off a line, the int8 2x2
//! kernel's loop ran at 57-65 cycles per `tdpbusd` against 20 aligned
//! (15.6 without loads). `Vec<u8>` promises only the alignment of `u8`, and
//! glibc's large blocks sit 16 bytes past a page, so every tile buffer of
//! [`super::QuantNet`] is one of these.

use std::ops::{Deref, DerefMut};

#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([u8; 64]);

/// `len` bytes, zero-initialised, the first on a 64-byte boundary.
#[derive(Clone)]
pub(crate) struct AlignedBytes {
    lines: Vec<Line>,
    len: usize,
}

impl AlignedBytes {
    pub(crate) fn zeroed(len: usize) -> AlignedBytes {
        AlignedBytes {
            lines: vec![Line([0; 64]); len.div_ceil(64)],
            len,
        }
    }
}

impl Deref for AlignedBytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        // SAFETY: `lines` holds at least `len` initialised bytes (64 per
        // line, `Line` has no padding), borrowed with `self`.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<u8>(), self.len) }
    }
}

impl DerefMut for AlignedBytes {
    fn deref_mut(&mut self) -> &mut [u8] {
        // SAFETY: as in `deref`, borrowed mutably with `self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<u8>(), self.len) }
    }
}

impl std::fmt::Debug for AlignedBytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBytes({} bytes)", self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_on_a_line_and_keeps_its_length() {
        for len in [0, 1, 63, 64, 65, 4096, 100_003] {
            let mut b = AlignedBytes::zeroed(len);
            assert_eq!(b.len(), len);
            assert!(b.iter().all(|&v| v == 0));
            if len > 0 {
                assert_eq!(b.as_ptr() as usize % 64, 0, "len {len}");
                b[len - 1] = 7;
                let c = b.clone();
                assert_eq!(c[len - 1], 7);
                assert_eq!(c.as_ptr() as usize % 64, 0, "clone of len {len}");
            }
        }
    }
}
