//! Compressed-sparse-column patterns and matrices.
//!
//! The solver sees the Jacobian as a fixed [`CscPattern`] and a value array. Symmetric
//! systems store only the lower triangle (row >= column). A pattern is shared through an
//! `Arc`: while the same `Arc` is handed in, linear solvers reuse their symbolic analysis.

use std::sync::Arc;

use grainpress_core::Real;

use crate::ordering::NodeGeometry;

/// The sparsity pattern of a square matrix in compressed-sparse-column form, rows sorted,
/// and where its unknowns sit in space if the problem knows (a hint for fill-reducing
/// orderings, not part of the pattern: equality ignores it).
#[derive(Clone, Debug)]
pub struct CscPattern {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    geometry: Option<Arc<NodeGeometry>>,
}

impl PartialEq for CscPattern {
    fn eq(&self, other: &Self) -> bool {
        (self.n, &self.col_ptr, &self.row_idx) == (other.n, &other.col_ptr, &other.row_idx)
    }
}

impl Eq for CscPattern {}

impl CscPattern {
    /// Builds an `n x n` pattern from `(row, column)` entries (any order, duplicates allowed).
    ///
    /// # Panics
    /// If an entry lies outside the matrix (a bug in the caller, not a user error).
    pub fn from_entries(n: usize, mut entries: Vec<(usize, usize)>) -> Arc<Self> {
        assert!(
            entries.iter().all(|&(r, c)| r < n && c < n),
            "pattern entry out of range"
        );
        entries.sort_unstable_by_key(|&(r, c)| (c, r));
        entries.dedup();
        let mut col_ptr = vec![0usize; n + 1];
        for &(_, c) in &entries {
            col_ptr[c + 1] += 1;
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        let row_idx = entries.into_iter().map(|(r, _)| r).collect();
        Arc::new(Self {
            n,
            col_ptr,
            row_idx,
            geometry: None,
        })
    }

    /// The same pattern with the positions of its unknowns, from which Cholesky takes a
    /// nested-dissection ordering ([`crate::ordering`]).
    pub fn with_geometry(self: Arc<Self>, geometry: Arc<NodeGeometry>) -> Arc<Self> {
        let mut p = Arc::unwrap_or_clone(self);
        p.geometry = Some(geometry);
        Arc::new(p)
    }

    /// Where the unknowns sit, if known.
    pub fn geometry(&self) -> Option<&Arc<NodeGeometry>> {
        self.geometry.as_ref()
    }

    /// Matrix dimension.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Column pointers (length n + 1).
    pub fn col_ptr(&self) -> &[usize] {
        &self.col_ptr
    }

    /// Row indices, sorted within each column.
    pub fn row_idx(&self) -> &[usize] {
        &self.row_idx
    }

    /// Position of entry `(row, col)` in the value array, if stored.
    pub fn find(&self, row: usize, col: usize) -> Option<usize> {
        let (lo, hi) = (self.col_ptr[col], self.col_ptr[col + 1]);
        self.row_idx[lo..hi]
            .binary_search(&row)
            .ok()
            .map(|k| lo + k)
    }

    /// Positions of the diagonal entries (`None` where a diagonal entry is not stored).
    pub fn diagonal_slots(&self) -> Vec<Option<usize>> {
        (0..self.n).map(|i| self.find(i, i)).collect()
    }

    /// y = A x, where `values` belong to this pattern; `lower_symmetric` means only the lower
    /// triangle is stored and the upper one is implied.
    pub fn matvec(&self, values: &[Real], x: &[Real], y: &mut [Real], lower_symmetric: bool) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for c in 0..self.n {
            // CSC loop: k indexes rows and values together.
            #[allow(clippy::needless_range_loop)]
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                let r = self.row_idx[k];
                let a = values[k];
                y[r] += a * x[c];
                if lower_symmetric && r != c {
                    y[c] += a * x[r];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_lookup_and_symmetric_matvec() {
        // [[4, 1, 0], [1, 3, 2], [0, 2, 5]], lower triangle stored.
        let p = CscPattern::from_entries(3, vec![(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (1, 0)]);
        assert_eq!(p.nnz(), 5);
        let mut v = vec![0.0; 5];
        for (r, c, a) in [
            (0, 0, 4.0),
            (1, 0, 1.0),
            (1, 1, 3.0),
            (2, 1, 2.0),
            (2, 2, 5.0),
        ] {
            v[p.find(r, c).unwrap()] = a;
        }
        assert_eq!(p.find(0, 2), None);
        let mut y = vec![0.0; 3];
        p.matvec(&v, &[1.0, 2.0, 3.0], &mut y, true);
        assert_eq!(y, vec![6.0, 13.0, 19.0]);
    }
}
