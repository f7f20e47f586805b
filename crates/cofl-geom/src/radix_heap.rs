//! A monotone radix heap keyed by `u64`, the priority queue of the grid Dijkstra.
//!
//! Dijkstra pops keys in non-decreasing order and only pushes keys at least as large as the last
//! one popped; a radix heap exploits that: an item lives in the bucket given by the highest bit in
//! which its key differs from the last popped key, so a push is O(1) and a pop redistributes one
//! bucket. Non-negative `f64` values order like their bit patterns, which is how distances are
//! used as keys.

/// Monotone min-priority queue of `(key, value)` pairs.
#[derive(Debug)]
pub(crate) struct RadixHeap {
    last: u64,
    len: usize,
    /// Bit `b` is set when bucket `b` is non-empty.
    occupied: u128,
    buckets: Vec<Vec<(u64, u32)>>,
}

impl RadixHeap {
    pub(crate) fn new() -> Self {
        Self {
            last: 0,
            len: 0,
            occupied: 0,
            buckets: (0..65).map(|_| Vec::new()).collect(),
        }
    }

    #[inline]
    fn bucket(&self, key: u64) -> usize {
        (64 - (key ^ self.last).leading_zeros()) as usize
    }

    /// Push `value` with `key`; `key` must not be below the last popped key.
    #[inline]
    pub(crate) fn push(&mut self, key: u64, value: u32) {
        debug_assert!(key >= self.last, "radix heap keys must be monotone");
        let b = self.bucket(key);
        self.buckets[b].push((key, value));
        self.occupied |= 1 << b;
        self.len += 1;
    }

    /// Pop a pair with the smallest key.
    #[inline]
    pub(crate) fn pop(&mut self) -> Option<(u64, u32)> {
        if self.len == 0 {
            return None;
        }
        if self.occupied & 1 == 0 {
            let i = self.occupied.trailing_zeros() as usize;
            let mut moved = std::mem::take(&mut self.buckets[i]);
            self.occupied &= !(1 << i);
            self.last = moved
                .iter()
                .map(|&(k, _)| k)
                .min()
                .expect("occupied bucket");
            for &(k, v) in &moved {
                let b = self.bucket(k);
                self.buckets[b].push((k, v));
                self.occupied |= 1 << b;
            }
            // Keep the allocation of the emptied bucket for later pushes.
            moved.clear();
            self.buckets[i] = moved;
        }
        self.len -= 1;
        let item = self.buckets[0].pop();
        if self.buckets[0].is_empty() {
            self.occupied &= !1;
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
