//! Bounds-checked little-endian reads over untrusted bytes.

/// Reads fields from `bytes[pos..end]`; every read checks the remaining length first and
/// gives `None` instead of reading past `end`. Positions are indices into the whole buffer,
/// so that errors can name the byte offset in the file.
pub(crate) struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    end: usize,
}

impl<'a> Cursor<'a> {
    /// A cursor over `bytes[pos..end]`; `end` is clamped to the buffer.
    pub(crate) fn new(bytes: &'a [u8], pos: usize, end: usize) -> Self {
        let end = end.min(bytes.len());
        Cursor {
            bytes,
            pos: pos.min(end),
            end,
        }
    }

    pub(crate) fn pos(&self) -> usize {
        self.pos
    }

    pub(crate) fn remaining(&self) -> usize {
        self.end - self.pos
    }

    pub(crate) fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if n > self.remaining() {
            return None;
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Some(s)
    }

    pub(crate) fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N)
            .map(|s| s.try_into().expect("take gave N bytes"))
    }

    pub(crate) fn u8(&mut self) -> Option<u8> {
        self.array::<1>().map(|[b]| b)
    }

    pub(crate) fn u32(&mut self) -> Option<u32> {
        self.array().map(u32::from_le_bytes)
    }

    pub(crate) fn u64(&mut self) -> Option<u64> {
        self.array().map(u64::from_le_bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_stop_at_end_without_moving() {
        let bytes = [1, 0, 0, 0, 2, 0, 0, 0, 9];
        let mut c = Cursor::new(&bytes, 0, 7);
        assert_eq!(c.u32(), Some(1));
        assert_eq!(c.u32(), None); // only 3 bytes left before `end`
        assert_eq!(c.pos(), 4);
        assert_eq!(c.take(3), Some(&[2, 0, 0][..]));
        assert_eq!(c.u8(), None);
        let mut past = Cursor::new(&bytes, 20, 30);
        assert_eq!((past.remaining(), past.u8()), (0, None));
    }
}
