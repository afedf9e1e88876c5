//! f32 buffers that start on a cache line.
//!
//! The kernels load and store whole 64-byte vectors (AVX-512) of packed
//! weights and activations. A `Vec<f32>` of the trunk's size is mapped by the
//! allocator at a page boundary plus its header (16 bytes here), so every one
//! of those vectors would straddle two cache lines, and a split load costs a
//! second load-port slot: the 256 x 256 x 256 product took 190 us instead of
//! 180 us on the AVX-512 Xeon it was measured on. [`Aligned`] keeps its floats
//! in 64-byte-aligned lines, so a vector at a multiple of 16 floats never
//! straddles. Only addresses change; no value does.

/// One cache line of floats.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct Line([f32; 16]);

const LINE: usize = 16;

/// A growable f32 buffer whose first float is 64-byte aligned.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct Aligned {
    lines: Vec<Line>,
    len: usize,
}

impl Aligned {
    /// The floats of `v`, copied.
    pub(crate) fn from_slice(v: &[f32]) -> Self {
        let mut out = Self::default();
        out.grow(v.len());
        out.as_mut_slice().copy_from_slice(v);
        out
    }

    /// Grows the buffer to at least `len` floats (new floats are 0.0); never
    /// shrinks it.
    pub(crate) fn grow(&mut self, len: usize) {
        if len > self.len {
            self.lines.resize(len.div_ceil(LINE), Line([0.0; LINE]));
            self.len = len;
        }
    }

    /// Floats held.
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    pub(crate) fn as_slice(&self) -> &[f32] {
        // SAFETY: `Line` is `repr(C)` over `[f32; 16]` (size 64, no padding),
        // so `lines` is `16 * lines.len() >= len` contiguous initialised f32.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<f32>(), self.len) }
    }

    pub(crate) fn as_mut_slice(&mut self) -> &mut [f32] {
        // SAFETY: as in `as_slice`, and `&mut self` makes the borrow unique.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<f32>(), self.len) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_on_a_line_and_keeps_values_through_growth_and_clone() {
        let mut a = Aligned::from_slice(&[1.0, 2.0, 3.0]);
        assert_eq!(a.as_slice(), &[1.0, 2.0, 3.0]);
        a.grow(40);
        assert_eq!(a.len(), 40);
        assert_eq!(&a.as_slice()[..4], &[1.0, 2.0, 3.0, 0.0]);
        a.grow(5);
        assert_eq!(a.len(), 40, "never shrinks");
        a.as_mut_slice()[39] = 7.0;
        let b = a.clone();
        for buf in [&a, &b] {
            assert_eq!(buf.as_slice().as_ptr() as usize % 64, 0);
            assert_eq!(buf.as_slice()[39], 7.0);
        }
        assert_eq!(Aligned::default().as_slice(), &[] as &[f32]);
    }
}
