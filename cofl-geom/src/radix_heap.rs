//! A monotone radix heap keyed by `u64`, the priority queue of the grid Dijkstra.
//!
//! Dijkstra pops keys in non-decreasing order and only pushes keys at least as large as the last
//! one popped; a radix heap exploits that. Keys are read as 16 digits of 4 bits: an item lives in
//! the bucket given by the most significant digit in which its key differs from the last
//! redistributed key (its *level*) and the value of that digit, so a push is O(1) and a pop
//! redistributes one bucket, whose items all move to lower levels. Four-bit digits move an item
//! about a quarter as often as one-bit levels. Non-negative `f64` values order like their bit
//! patterns, which is how distances are used as keys.

/// Bits per digit.
const DIGIT_BITS: u32 = 4;
/// Values of one digit.
const DIGITS: usize = 1 << DIGIT_BITS;
/// Digits of a `u64` key.
const LEVELS: usize = 64usize.div_ceil(DIGIT_BITS as usize);

/// Monotone min-priority queue of `(key, value)` pairs.
#[derive(Debug)]
pub(crate) struct RadixHeap {
    /// The key all buckets are relative to: the smallest key of the last redistributed bucket.
    last: u64,
    len: usize,
    /// Bit `l` is set when some bucket of level `l` is non-empty.
    levels: u32,
    /// Bit `d` of `occupied[l]` is set when bucket `(l, d)` is non-empty.
    occupied: [u32; LEVELS],
    /// Bucket `(l, d)` at index `l * DIGITS + d`. Every key in it agrees with `last` above digit
    /// `l` and has the value `d` there (greater than `last`'s digit when `l > 0`), so buckets in
    /// index order hold ever larger keys, and the keys of one level-0 bucket are all equal.
    buckets: Vec<Vec<(u64, u32)>>,
}

impl RadixHeap {
    pub(crate) fn new() -> Self {
        Self {
            last: 0,
            len: 0,
            levels: 0,
            occupied: [0; LEVELS],
            buckets: (0..LEVELS * DIGITS).map(|_| Vec::new()).collect(),
        }
    }

    /// Insert into the bucket of `key` relative to `last`, without counting it.
    #[inline]
    fn insert(&mut self, key: u64, value: u32) {
        // `| 1` puts keys equal to `last` on level 0.
        let level = (63 - ((key ^ self.last) | 1).leading_zeros()) / DIGIT_BITS;
        let digit = ((key >> (level * DIGIT_BITS)) as usize) & (DIGITS - 1);
        self.buckets[level as usize * DIGITS + digit].push((key, value));
        self.occupied[level as usize] |= 1 << digit;
        self.levels |= 1 << level;
    }

    /// Mark bucket `(level, digit)` empty.
    #[inline]
    fn vacate(&mut self, level: usize, digit: usize) {
        self.occupied[level] &= !(1 << digit);
        if self.occupied[level] == 0 {
            self.levels &= !(1 << level);
        }
    }

    /// Push `value` with `key`; `key` must not be below the last popped key.
    #[inline]
    pub(crate) fn push(&mut self, key: u64, value: u32) {
        debug_assert!(key >= self.last, "radix heap keys must be monotone");
        self.insert(key, value);
        self.len += 1;
    }

    /// Pop a pair with the smallest key.
    #[inline]
    pub(crate) fn pop(&mut self) -> Option<(u64, u32)> {
        if self.len == 0 {
            return None;
        }
        let level = self.levels.trailing_zeros() as usize;
        let mut digit = self.occupied[level].trailing_zeros() as usize;
        if level > 0 {
            // Redistribute the lowest bucket relative to its smallest key: every item moves to a
            // lower level, the smallest ones to level 0.
            let b = level * DIGITS + digit;
            let mut moved = std::mem::take(&mut self.buckets[b]);
            self.vacate(level, digit);
            self.last = moved
                .iter()
                .map(|&(k, _)| k)
                .min()
                .expect("occupied bucket");
            for &(k, v) in &moved {
                self.insert(k, v);
            }
            // Keep the allocation of the emptied bucket for later pushes.
            moved.clear();
            self.buckets[b] = moved;
            digit = self.occupied[0].trailing_zeros() as usize;
        }
        self.len -= 1;
        let item = self.buckets[digit].pop();
        if self.buckets[digit].is_empty() {
            self.vacate(0, digit);
        }
        item
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pops_in_key_order_with_monotone_pushes() {
        let mut h = RadixHeap::new();
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
            state >> 40
        };
        for i in 0..100 {
            h.push(next(), i);
        }
        let mut last = 0;
        let mut popped = 0;
        while let Some((k, _)) = h.pop() {
            assert!(k >= last);
            last = k;
            popped += 1;
            if popped < 300 {
                h.push(k + next() % 1000, popped);
            }
        }
        assert_eq!(popped, 100 + 299);
    }

    #[test]
    fn float_bits_are_monotone_keys() {
        let mut h = RadixHeap::new();
        for v in [3.5f64, 0.0, 1e-9, 2.0, 2.0, 1e6] {
            h.push(v.to_bits(), 0);
        }
        let got: Vec<f64> =
            std::iter::from_fn(|| h.pop().map(|(k, _)| f64::from_bits(k))).collect();
        assert_eq!(got, vec![0.0, 1e-9, 2.0, 2.0, 3.5, 1e6]);
    }
}
