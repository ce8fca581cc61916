//! [`RowBits`]: one bit per cell of a grid's rows.

use std::ops::Range;

use crate::GridGeometry;

/// One bit per cell, each row of cells starting a new 64-bit word, so that a
/// run of cells along a row is a few words' bits: the map's per-voxel flags
/// are skipped, and a disc of cells is marked, 64 cells at a time.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RowBits {
    words_per_row: usize,
    words: Vec<u64>,
}

impl RowBits {
    /// All clear: `rows` rows of `width` cells.
    pub fn new(width: u32, rows: usize) -> Self {
        let words_per_row = (width as usize).div_ceil(64);
        Self { words_per_row, words: vec![0; words_per_row * rows] }
    }

    /// All clear, one row per grid row (row `k * ny + j` holds the voxels `(·, j, k)`).
    pub fn for_grid(grid: &GridGeometry) -> Self {
        Self::new(grid.nx, grid.ny as usize * grid.nz as usize)
    }

    pub fn words_per_row(&self) -> usize {
        self.words_per_row
    }

    /// Every row's words, row after row.
    pub fn words(&self) -> &[u64] {
        &self.words
    }

    pub fn words_mut(&mut self) -> &mut [u64] {
        &mut self.words
    }

    /// The words of row `row`.
    #[inline]
    pub fn row(&self, row: usize) -> &[u64] {
        &self.words[row * self.words_per_row..(row + 1) * self.words_per_row]
    }

    #[inline]
    pub fn get(&self, row: usize, cell: u32) -> bool {
        self.words[row * self.words_per_row + cell as usize / 64] & (1 << (cell % 64)) != 0
    }

    #[inline]
    pub fn set(&mut self, row: usize, cell: u32, value: bool) {
        let word = &mut self.words[row * self.words_per_row + cell as usize / 64];
        let bit = 1u64 << (cell % 64);
        if value { *word |= bit } else { *word &= !bit }
    }

    /// Sets the bits `cells` of row `row`; returns how many were not set before.
    pub fn set_run(&mut self, row: usize, cells: Range<u32>) -> u64 {
        let (start, end) = (cells.start as usize, cells.end as usize);
        if start >= end {
            return 0;
        }
        let words = &mut self.words[row * self.words_per_row..(row + 1) * self.words_per_row];
        let mut new = 0;
        let first = start / 64;
        for (w, word) in (first..).zip(&mut words[first..=(end - 1) / 64]) {
            let (lo, hi) = (start.max(w * 64) - w * 64, end.min(w * 64 + 64) - w * 64);
            let mask = if hi - lo == 64 { u64::MAX } else { ((1u64 << (hi - lo)) - 1) << lo };
            new += u64::from((mask & !*word).count_ones());
            *word |= mask;
        }
        new
    }

    /// Clears every bit.
    pub fn clear(&mut self) {
        self.words.fill(0);
    }

    /// Heap bytes held.
    pub fn memory_bytes(&self) -> usize {
        self.words.capacity() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// The word-at-a-time marking against one flag per cell.
        #[test]
        fn set_run_counts_the_cells_it_newly_marks(
            width in 1u32..300,
            runs in proptest::collection::vec((0usize..3, 0u32..300, 0u32..300), 0..40),
        ) {
            let mut bits = RowBits::new(width, 3);
            let mut flags = vec![false; 3 * width as usize];
            for (row, a, b) in runs {
                let cells = a.min(b).min(width)..a.max(b).min(width);
                let mut new = 0;
                for i in cells.clone() {
                    let flag = &mut flags[row * width as usize + i as usize];
                    new += u64::from(!*flag);
                    *flag = true;
                }
                proptest::prop_assert_eq!(bits.set_run(row, cells), new);
            }
            for row in 0..3 {
                for i in 0..width {
                    proptest::prop_assert_eq!(bits.get(row, i), flags[row * width as usize + i as usize]);
                }
            }
        }

        /// Single-bit writes are read back and touch no other cell.
        #[test]
        fn set_and_get_agree_with_one_flag_per_cell(
            width in 1u32..200,
            writes in proptest::collection::vec((0usize..2, 0u32..200, proptest::bool::ANY), 0..60),
        ) {
            let mut bits = RowBits::new(width, 2);
            let mut flags = vec![false; 2 * width as usize];
            for (row, i, value) in writes {
                let i = i % width;
                bits.set(row, i, value);
                flags[row * width as usize + i as usize] = value;
            }
            for row in 0..2 {
                for i in 0..width {
                    proptest::prop_assert_eq!(bits.get(row, i), flags[row * width as usize + i as usize]);
                }
            }
        }
    }
}
