//! Neighbour search: which spheres are within a margin of each other or of a wall.
//!
//! The contact model re-runs this search whenever particles have moved by more than part of
//! the margin, so it must be cheap for beds of tens of thousands of spheres. Sphere pairs come
//! from parry3d's bounding-volume hierarchy: one AABB per sphere, grown by half the margin,
//! a binned-SAH build, then a self-traversal of the tree (`traverse_bvtt_single_tree`), whose
//! candidate pairs are filtered by the exact sphere distance. The tree is rebuilt from scratch
//! on every call (about as fast as a refit for a bed that moved, and always of full quality);
//! the leaf and pair buffers are reused between calls. A random 40,000-sphere bed takes
//! 48 ms (criterion median, `benches/neighbour.rs`; 2,000 spheres: 1.36 ms). On the jammed
//! 40,000-sphere die bed, whose FIRE relaxation rebuilds the list every 15 iterations or so,
//! rebuilds are a fifth of the run (docs/benchmarks/README.md): a uniform cell grid for
//! near-monodisperse beds is the candidate to measure against this. Sphere-wall pairs are a
//! direct loop over spheres and walls, as there are only a handful of walls.

use grainpress_core::{Real, Vec3};
use parry3d_f64::bounding_volume::Aabb;
use parry3d_f64::math::Point;
use parry3d_f64::partitioning::{Bvh, BvhBuildStrategy, BvhWorkspace};

use crate::wall::Wall;

/// Reusable neighbour search over a set of spheres.
///
/// Results are sorted, so they do not depend on the internal layout of the tree: two calls on
/// the same input give the same output.
#[derive(Default)]
pub struct NeighbourSearch {
    workspace: BvhWorkspace,
    leaves: Vec<Aabb>,
    pairs: Vec<[u32; 2]>,
}

impl std::fmt::Debug for NeighbourSearch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NeighbourSearch")
            .field("leaves", &self.leaves.len())
            .finish()
    }
}

impl NeighbourSearch {
    /// An empty search; buffers grow on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// All pairs `i < j` with `|x_i - x_j| - r_i - r_j < margin`, sorted lexicographically.
    ///
    /// `centers` and `radii` must have the same length (only the common prefix is used
    /// otherwise). A negative `margin` is allowed (it asks for pairs overlapping by more than
    /// `-margin`).
    pub fn sphere_pairs(
        &mut self,
        centers: &[Vec3],
        radii: &[Real],
        margin: Real,
    ) -> Vec<[u32; 2]> {
        let n = centers.len().min(radii.len());
        debug_assert_eq!(
            centers.len(),
            radii.len(),
            "centers and radii differ in length"
        );
        self.pairs.clear();
        if n < 2 {
            return Vec::new();
        }
        // Two spheres can be closer than `margin` only if their AABBs, each grown by half the
        // margin, overlap along every axis.
        let grow = 0.5 * margin.max(0.0);
        self.leaves.clear();
        self.leaves
            .extend(centers[..n].iter().zip(&radii[..n]).map(|(c, &r)| {
                let h = Vec3::repeat(r + grow);
                Aabb::new(Point::from(c - h), Point::from(c + h))
            }));
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &self.leaves);
        let pairs = &mut self.pairs;
        bvh.traverse_bvtt_single_tree::<false>(&mut self.workspace, &mut |a, b| {
            let (i, j) = (a as usize, b as usize);
            let reach = radii[i] + radii[j] + margin;
            if reach > 0.0 && (centers[i] - centers[j]).norm_squared() < reach * reach {
                pairs.push(if a < b { [a, b] } else { [b, a] });
            }
        });
        self.pairs.sort_unstable();
        self.pairs.dedup();
        self.pairs.clone()
    }

    /// All `(sphere i, wall k)` with `walls[k].signed_distance(x_i) - r_i < margin`, sorted by
    /// `(i, k)`.
    pub fn wall_pairs(
        &mut self,
        centers: &[Vec3],
        radii: &[Real],
        walls: &[Wall],
        margin: Real,
    ) -> Vec<(u32, u32)> {
        debug_assert_eq!(
            centers.len(),
            radii.len(),
            "centers and radii differ in length"
        );
        let mut out = Vec::new();
        for (i, (c, &r)) in centers.iter().zip(radii).enumerate() {
            for (k, w) in walls.iter().enumerate() {
                if w.signed_distance(c) - r < margin {
                    out.push((i as u32, k as u32));
                }
            }
        }
        out
    }
}

/// Brute-force O(N^2) reference for [`NeighbourSearch::sphere_pairs`], used by tests and
/// benchmarks.
pub fn sphere_pairs_brute_force(centers: &[Vec3], radii: &[Real], margin: Real) -> Vec<[u32; 2]> {
    let mut out = Vec::new();
    for i in 0..centers.len() {
        for j in i + 1..centers.len() {
            if (centers[i] - centers[j]).norm() - radii[i] - radii[j] < margin {
                out.push([i as u32, j as u32]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_bed(n: usize, seed: u64) -> (Vec<Vec3>, Vec<Real>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // A box holding about 40 % sphere volume, so pairs are plentiful.
        let side = (n as Real * 4.2 / 0.4).cbrt();
        let centers = (0..n)
            .map(|_| {
                Vec3::new(
                    rng.random_range(0.0..side),
                    rng.random_range(0.0..side),
                    rng.random_range(0.0..side),
                )
            })
            .collect();
        let radii = (0..n).map(|_| rng.random_range(0.5..1.5)).collect();
        (centers, radii)
    }

    #[test]
    fn sphere_pairs_match_brute_force_on_polydisperse_sets() {
        let mut search = NeighbourSearch::new();
        for (n, seed, margin) in [(2, 1, 0.2), (3, 2, 0.0), (300, 3, 0.2), (1500, 4, 0.25)] {
            let (c, r) = random_bed(n, seed);
            let fast = search.sphere_pairs(&c, &r, margin);
            let slow = sphere_pairs_brute_force(&c, &r, margin);
            assert_eq!(fast, slow, "n = {n}, margin = {margin}");
            assert!(n < 100 || !fast.is_empty());
        }
    }

    #[test]
    fn sphere_pairs_with_negative_margin_finds_overlaps_only() {
        let c = vec![
            Vec3::zeros(),
            Vec3::new(1.9, 0.0, 0.0),
            Vec3::new(0.0, 2.05, 0.0),
        ];
        let r = vec![1.0; 3];
        let mut search = NeighbourSearch::default();
        assert_eq!(search.sphere_pairs(&c, &r, -0.05), vec![[0, 1]]);
        assert_eq!(search.sphere_pairs(&c, &r, 0.1), vec![[0, 1], [0, 2]]);
        assert!(search.sphere_pairs(&c[..1], &r[..1], 1.0).is_empty());
    }

    #[test]
    fn wall_pairs_match_brute_force() {
        let (c, r) = random_bed(500, 7);
        let side = c.iter().fold(0.0_f64, |m, x| m.max(x.x));
        let walls = vec![
            Wall::plane("bottom", Vec3::zeros(), Vec3::z()),
            Wall::plane("top", Vec3::new(0.0, 0.0, side), -Vec3::z()),
            Wall::cylinder_inside("die", 0.5 * side),
        ];
        let got = NeighbourSearch::new().wall_pairs(&c, &r, &walls, 0.3);
        let mut want = Vec::new();
        for i in 0..c.len() {
            for (k, w) in walls.iter().enumerate() {
                if w.signed_distance(&c[i]) - r[i] < 0.3 {
                    want.push((i as u32, k as u32));
                }
            }
        }
        assert_eq!(got, want);
        assert!(want.len() > 10);
    }
}
