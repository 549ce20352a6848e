//! Neighbour search: which spheres are within a margin of each other or of a wall.
//!
//! The contact model re-runs this search whenever particles have moved by more than part of
//! the margin, so it must be cheap for beds of tens of thousands of spheres: on the jammed
//! 40,000-sphere die bed, whose FIRE relaxation rebuilds the list every 15 iterations or so,
//! rebuilds were a fifth of the run (docs/benchmarks/README.md).
//!
//! - **Beds of similar sizes** (largest radius at most twice the smallest, every bed of the
//!   reference study) use a uniform grid of cells one largest reach wide: a counting sort of
//!   the spheres by cell, then, in cell order, each sphere against the rest of its row of
//!   cells, the next row and the layer above (a half stencil, each pair once), with the
//!   distance test written without a branch. Random 40,000-sphere bed: 15-19 ms with the
//!   second core busy, against 48 ms for the tree (criterion, `benches/neighbour.rs`).
//! - **Wider size distributions** use parry3d's bounding-volume hierarchy, where a grid's
//!   cells would hold many small spheres: one AABB per sphere, grown by half the margin, a
//!   binned-SAH build, then a self-traversal of the tree (`traverse_bvtt_single_tree`), whose
//!   candidate pairs are filtered by the exact sphere distance. The tree is rebuilt from
//!   scratch on every call (about as fast as a refit for a bed that moved, and always of full
//!   quality).
//!
//! Both give the same sorted list, so a run does not depend on which was used; the buffers
//! are reused between calls.
//!
//! A Verlet list's rebuilds ask for the pairs of a bed that has moved a little since the last
//! call. A search made with [`NeighbourSearch::with_shell`] keeps the pairs within a wider
//! margin (a shell of three margins) and answers from them by filtering while no two spheres
//! can have closed its skin; the few spheres that moved further are searched directly, each
//! against every other. On the jammed 40,000-sphere bed a shell serves about five calls
//! (ARCHITECTURE.md, "The list's rebuilds answered from a shell"). Sphere-wall pairs are a
//! direct loop over spheres and walls, as there are only a handful of walls. From 4,000
//! spheres (`SPLIT_FROM`) the passes over spheres or pairs run in two halves on two threads
//! ([`grainpress_core::parallel::both_if`]), joined in their order: the same list.

use grainpress_core::parallel::both_if;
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
    grid: Grid,
    /// Whether sphere pairs are answered from a [`Shell`] ([`NeighbourSearch::with_shell`]).
    keep_shell: bool,
    shell: Option<Shell>,
    shell_builds: u64,
}

/// The sphere pairs within a wider margin (`margin + skin`) at the positions `at`, from which
/// later calls at `margin` are answered while no two spheres can have closed the skin:
/// every sphere has moved by at most [`Shell::SLOW`] of it, but a few, whose pairs are
/// searched directly.
struct Shell {
    margin: Real,
    skin: Real,
    at: Vec<Vec3>,
    radii: Vec<Real>,
    pairs: Vec<[u32; 2]>,
    fast: Vec<bool>,
}

impl Shell {
    /// A sphere moved by more than this fraction of the skin is searched directly; two
    /// spheres that moved less can have closed at most 0.9 of it, and a pair outside the
    /// shell is then still at least a tenth of the skin beyond `margin`.
    const SLOW: Real = 0.45;
    /// Spheres searched directly (each against every other) before the shell is rebuilt.
    const FAST_MAX: usize = 16;

    /// The pairs within `margin` at `centers`, if the shell still holds them all; the same
    /// list, in the same order, as a search from scratch. A bed of [`SPLIT_FROM`] spheres or
    /// more is answered in two halves on two threads ([`both_if`]), each over half of the
    /// spheres or of the kept pairs, and the halves are joined in their order.
    fn answer(&mut self, centers: &[Vec3], radii: &[Real], margin: Real) -> Option<Vec<[u32; 2]>> {
        let n = centers.len();
        if margin != self.margin || self.at.len() != n || self.radii[..] != radii[..] {
            return None;
        }
        let split = n >= SPLIT_FROM;
        let half = middle(split, n);
        let slow = Self::SLOW * self.skin;
        let Self {
            at, pairs, fast, ..
        } = self;
        // The spheres from `first` on that moved by more than `slow`, each flagged in `fast`;
        // `None` for a centre that is not finite or for more than FAST_MAX of them.
        let moved = |first: usize, at: &[Vec3], fast: &mut [bool]| -> Option<Vec<usize>> {
            let mut moved = Vec::new();
            for (k, ((c, a), f)) in centers[first..].iter().zip(at).zip(fast).enumerate() {
                let d2 = (c - a).norm_squared();
                if !d2.is_finite() {
                    return None;
                }
                *f = d2 > slow * slow;
                if *f {
                    if moved.len() == Self::FAST_MAX {
                        return None;
                    }
                    moved.push(first + k);
                }
            }
            Some(moved)
        };
        let (fast_lo, fast_hi) = fast.split_at_mut(half);
        let (lo, hi) = both_if(
            split,
            || moved(0, &at[..half], fast_lo),
            || moved(half, &at[half..], fast_hi),
        );
        let mut moved = lo?;
        moved.extend(hi?);
        if moved.len() > Self::FAST_MAX {
            return None;
        }
        let fast: &[bool] = fast;
        let close =
            |i: usize, j: usize| within(&centers[i], &centers[j], radii[i], radii[j], margin);
        let keep = |pairs: &[[u32; 2]]| -> Vec<[u32; 2]> {
            let kept = pairs.iter().filter(|&&[i, j]| {
                let (i, j) = (i as usize, j as usize);
                !fast[i] && !fast[j] && close(i, j)
            });
            kept.copied().collect()
        };
        let m = middle(split, pairs.len());
        let (mut kept, tail) = both_if(split, || keep(&pairs[..m]), || keep(&pairs[m..]));
        kept.extend_from_slice(&tail);
        if moved.is_empty() {
            return Some(kept);
        }
        // The fast spheres' pairs, against the spheres of each half.
        let direct = |others: std::ops::Range<usize>| -> Vec<[u32; 2]> {
            let pairs = moved.iter().flat_map(|&f| {
                others
                    .clone()
                    .filter(move |&j| j != f && close(f, j))
                    .map(move |j| [f.min(j) as u32, f.max(j) as u32])
            });
            pairs.collect()
        };
        let (mut direct, more) = both_if(split, || direct(0..half), || direct(half..n));
        direct.extend(more);
        direct.sort_unstable();
        direct.dedup();
        // The two sorted lists merged (none of `kept` touches a fast sphere).
        let mut out = Vec::with_capacity(kept.len() + direct.len());
        let mut direct = direct.into_iter().peekable();
        for p in kept {
            while let Some(d) = direct.next_if(|d| *d < p) {
                out.push(d);
            }
            out.push(p);
        }
        out.extend(direct);
        Some(out)
    }
}

/// Spheres from which a search is made in two halves on two threads: about the size from which
/// the relaxation's force pass is ([`grainpress_core::parallel`]); below it the hand-offs
/// cost more than they give.
const SPLIT_FROM: usize = 4_000;

/// Where a pass over `len` items is cut into the halves of [`both_if`]: the middle if
/// `split`, otherwise the end (the second half empty, nothing to join).
fn middle(split: bool, len: usize) -> usize {
    if split { len / 2 } else { len }
}

/// Largest ratio of the largest to the smallest radius for which sphere pairs come from a
/// uniform grid rather than the tree: with cells of the largest diameter plus the margin,
/// a cell then holds at most about eight times as many spheres as a monodisperse bed's.
const GRID_SIZE_RATIO: Real = 2.0;

/// Whether two spheres are closer than `margin`: the one test of every path (the grid, the
/// tree, a shell's filter), so that each gives the same pairs, bit for bit.
#[inline(always)]
fn within(ci: &Vec3, cj: &Vec3, ri: Real, rj: Real, margin: Real) -> bool {
    let reach = ri + rj + margin;
    reach > 0.0 && (ci - cj).norm_squared() < reach * reach
}

/// Buffers of the uniform grid (a counting sort of the spheres by cell).
#[derive(Default)]
struct Grid {
    cell_of: Vec<u32>,
    start: Vec<u32>,
    /// The spheres in cell order: centre, radius, index.
    sorted: Vec<(Vec3, Real, u32)>,
    /// Pairs in the order found (by the spheres of the first half, and of the second),
    /// and offsets by first index.
    found: Vec<[u32; 2]>,
    found_hi: Vec<[u32; 2]>,
    fill: Vec<u32>,
}

/// Sphere pairs closer than `margin` from a uniform grid of cells at least as wide as the
/// largest reach (2 rmax + margin), so that a sphere's partners lie in its own cell and the
/// 26 around it; sorted by (i, j). The cell count is held to about twice the sphere count
/// (cells grow for a sparse set), so memory stays linear.
fn grid_pairs(
    centers: &[Vec3],
    radii: &[Real],
    margin: Real,
    rmax: Real,
    grid: &mut Grid,
    pairs: &mut Vec<[u32; 2]>,
) {
    let n = centers.len();
    let (lo, hi) = centers.iter().fold(
        (
            Vec3::repeat(Real::INFINITY),
            Vec3::repeat(Real::NEG_INFINITY),
        ),
        |(lo, hi), c| (lo.inf(c), hi.sup(c)),
    );
    let span = hi - lo;
    let mut cell = (2.0 * rmax + margin.max(0.0)).max(Real::MIN_POSITIVE);
    let dims = |cell: Real| span.map(|s| (s / cell).floor() as usize + 1);
    let mut d = dims(cell);
    while d.x.saturating_mul(d.y).saturating_mul(d.z) > 2 * n + 27 {
        cell *= 1.25;
        d = dims(cell);
    }
    let index = |c: &Vec3| -> [usize; 3] {
        let q = (c - lo) / cell;
        [
            (q.x as usize).min(d.x - 1),
            (q.y as usize).min(d.y - 1),
            (q.z as usize).min(d.z - 1),
        ]
    };
    let flat = |[x, y, z]: [usize; 3]| (z * d.y + y) * d.x + x;
    let cells = d.x * d.y * d.z;
    let Grid {
        cell_of,
        start,
        sorted,
        found,
        found_hi,
        fill,
    } = grid;
    cell_of.clear();
    cell_of.extend(centers.iter().map(|c| flat(index(c)) as u32));
    start.clear();
    start.resize(cells + 1, 0);
    for &k in cell_of.iter() {
        start[k as usize + 1] += 1;
    }
    for k in 0..cells {
        start[k + 1] += start[k];
    }
    sorted.clear();
    sorted.resize(n, (Vec3::zeros(), 0.0, 0));
    fill.clear();
    fill.extend_from_slice(&start[..cells]);
    for (i, &k) in cell_of.iter().enumerate() {
        sorted[fill[k as usize] as usize] = (centers[i], radii[i], i as u32);
        fill[k as usize] += 1;
    }
    // Spheres in cell order, so that consecutive ones read the same runs of neighbours.
    // Each pair is visited once, from the earlier sphere in that order: the rest of its own
    // row of cells, the next row, and the three rows of the layer above (a half stencil).
    // The pairs are written without a branch on the distance test, whose outcome is
    // unpredictable: every candidate is stored, and the count only moves for a pair. The
    // spheres of a large bed are visited in two halves on two threads, the second half's
    // pairs then put after the first's: the order of one pass.
    let (sorted, start) = (&sorted[..], &start[..]);
    let visit = |spheres: std::ops::Range<usize>, found: &mut Vec<[u32; 2]>| {
        found.clear();
        let mut count = 0;
        for (a, &(ci, ri, i)) in spheres.clone().zip(&sorted[spheres]) {
            let [x, y, z] = index(&ci);
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(d.x - 1));
            let row = |cy: usize, cz: usize| {
                start[flat([x0, cy, cz])] as usize..start[flat([x1, cy, cz]) + 1] as usize
            };
            let own = a + 1..row(y, z).end;
            let next = (y + 1 < d.y).then(|| row(y + 1, z));
            let above = (z + 1 < d.z)
                .then(|| (y.saturating_sub(1)..=(y + 1).min(d.y - 1)).map(move |cy| row(cy, z + 1)))
                .into_iter()
                .flatten();
            for run in std::iter::once(own).chain(next).chain(above) {
                if found.len() < count + run.len() {
                    found.resize(2 * (count + run.len()), [0, 0]);
                }
                for &(cj, rj, j) in &sorted[run] {
                    found[count] = [i.min(j), i.max(j)];
                    count += usize::from(within(&ci, &cj, ri, rj, margin));
                }
            }
        }
        found.truncate(count);
    };
    let split = n >= SPLIT_FROM;
    let half = middle(split, n);
    both_if(split, || visit(0..half, found), || visit(half..n, found_hi));
    found.extend_from_slice(found_hi);
    // Sorted by (i, j) without comparisons: a counting sort by the second index, then a
    // stable one by the first.
    let by = |key: usize, from: &[[u32; 2]], to: &mut Vec<[u32; 2]>, fill: &mut Vec<u32>| {
        fill.clear();
        fill.resize(n + 1, 0);
        for p in from {
            fill[p[key] as usize + 1] += 1;
        }
        for i in 0..n {
            fill[i + 1] += fill[i];
        }
        to.clear();
        to.resize(from.len(), [0, 0]);
        for &p in from {
            let k = &mut fill[p[key] as usize];
            to[*k as usize] = p;
            *k += 1;
        }
    };
    by(1, found, pairs, fill);
    by(0, pairs, found, fill);
    std::mem::swap(found, pairs);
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

    /// A search for a Verlet list's rebuilds: it keeps the sphere pairs within three times
    /// the margin it was asked for (a skin of two margins), and answers later calls at that
    /// margin from them while the spheres have moved by at most 0.9 of the margin (but up to
    /// 16 of them, whose pairs it searches directly), with the same list, in the same order,
    /// as a search from scratch.
    pub fn with_shell() -> Self {
        Self {
            keep_shell: true,
            ..Self::default()
        }
    }

    /// How many times the pairs within the wider margin were searched from scratch
    /// ([`NeighbourSearch::with_shell`]).
    pub fn shell_builds(&self) -> u64 {
        self.shell_builds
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
        let (centers, radii) = (&centers[..n], &radii[..n]);
        if !self.keep_shell || n < 2 || margin.is_nan() || margin <= 0.0 {
            return self.search(centers, radii, margin);
        }
        if let Some(pairs) = self
            .shell
            .as_mut()
            .and_then(|s| s.answer(centers, radii, margin))
        {
            return pairs;
        }
        let skin = 2.0 * margin;
        let pairs = self.search(centers, radii, margin + skin);
        self.shell_builds += 1;
        let shell = self.shell.insert(Shell {
            margin,
            skin,
            at: centers.to_vec(),
            radii: radii.to_vec(),
            pairs,
            fast: vec![false; n],
        });
        match shell.answer(centers, radii, margin) {
            Some(pairs) => pairs,
            None => self.search(centers, radii, margin),
        }
    }

    /// [`NeighbourSearch::sphere_pairs`] from scratch.
    fn search(&mut self, centers: &[Vec3], radii: &[Real], margin: Real) -> Vec<[u32; 2]> {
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
        let (rmin, rmax) = radii[..n]
            .iter()
            .fold((Real::INFINITY, 0.0), |(a, b): (Real, Real), &r| {
                (a.min(r), b.max(r))
            });
        let finite = centers[..n].iter().all(|c| c.iter().all(|x| x.is_finite()));
        if finite && rmin > 0.0 && rmax <= GRID_SIZE_RATIO * rmin {
            grid_pairs(
                &centers[..n],
                &radii[..n],
                margin,
                rmax,
                &mut self.grid,
                &mut self.pairs,
            );
            return std::mem::take(&mut self.pairs);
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
            if within(&centers[i], &centers[j], radii[i], radii[j], margin) {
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
        // In two halves of the spheres for a large bed, the second's pairs after the first's.
        let pass = |first: usize, centers: &[Vec3], radii: &[Real]| {
            let mut out = Vec::new();
            for (i, (c, &r)) in (first..).zip(centers.iter().zip(radii)) {
                for (k, w) in walls.iter().enumerate() {
                    if w.signed_distance(c) - r < margin {
                        out.push((i as u32, k as u32));
                    }
                }
            }
            out
        };
        let n = centers.len().min(radii.len());
        let split = n >= SPLIT_FROM;
        let half = middle(split, n);
        let (mut out, rest) = both_if(
            split,
            || pass(0, &centers[..half], &radii[..half]),
            || pass(half, &centers[half..n], &radii[half..n]),
        );
        out.extend(rest);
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
    fn sphere_pairs_of_similar_sizes_come_from_the_grid_and_match_brute_force() {
        let mut search = NeighbourSearch::new();
        for (n, seed, margin, spread) in [
            (2, 1, 0.2, 0.0),
            (500, 2, 0.15, 0.0),
            (1500, 3, 0.25, 0.9),
            (1500, 4, 0.0, 0.5),
            (800, 5, -0.1, 0.3),
            // Above SPLIT_FROM: the spheres visited in two halves.
            (5000, 7, 0.15, 0.2),
        ] {
            let (c, r) = random_bed(n, seed);
            // Radii within a ratio of 2: 1 .. 1 + spread.
            let r: Vec<Real> = r.iter().map(|x| 1.0 + spread * (x - 0.5)).collect();
            let fast = search.sphere_pairs(&c, &r, margin);
            let slow = sphere_pairs_brute_force(&c, &r, margin);
            assert_eq!(fast, slow, "n = {n}, margin = {margin}, spread = {spread}");
            assert!(n < 100 || !fast.is_empty());
            assert!(search.grid.start.len() > 1, "the grid was used");
        }
        // A sparse set (two far clusters) keeps the cell count near the sphere count.
        let (mut c, r) = random_bed(400, 6);
        for x in c.iter_mut().skip(200) {
            *x += Vec3::new(1e4, -3e3, 5e3);
        }
        let r = vec![1.0; r.len()];
        assert_eq!(
            search.sphere_pairs(&c, &r, 0.1),
            sphere_pairs_brute_force(&c, &r, 0.1)
        );
        assert!(search.grid.start.len() <= 2 * 400 + 28);
    }

    #[test]
    fn a_kept_shell_answers_as_a_search_from_scratch() {
        // A bed that moves a little at each call, with a few spheres that move far: the
        // search with a shell returns what a fresh search does, and rebuilds the shell only
        // once the slow spheres may have closed its skin or too many moved far.
        // The first bed above SPLIT_FROM (answered in halves), the second below it.
        for (n, spread, margin) in [(5000, 0.0, 0.15), (2000, 0.8, 0.3)] {
            let (mut c, r) = random_bed(n, 11);
            let r: Vec<Real> = r.iter().map(|x| 1.0 + spread * (x - 0.5)).collect();
            let mut rng = ChaCha8Rng::seed_from_u64(12);
            let mut kept = NeighbourSearch::with_shell();
            let (mut answered, mut with_fast) = (0, 0);
            for call in 0..60 {
                let got = kept.sphere_pairs(&c, &r, margin);
                assert_eq!(
                    got,
                    NeighbourSearch::new().sphere_pairs(&c, &r, margin),
                    "{call}"
                );
                assert!(got.len() > 1000);
                answered += 1;
                // Every sphere by up to 0.02 margins, and at some calls a few by 1.5.
                for x in c.iter_mut() {
                    *x += Vec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    ) * (0.02 * margin / 3.0_f64.sqrt());
                }
                if call % 3 == 1 {
                    with_fast += 1;
                    for _ in 0..rng.random_range(1..6) {
                        let k = rng.random_range(0..c.len());
                        c[k] += Vec3::new(1.2 * margin, -0.6 * margin, 0.6 * margin);
                    }
                }
            }
            let builds = kept.shell_builds() as usize;
            assert!(
                builds >= 2 && 3 * builds < answered,
                "{builds} of {answered}"
            );
            assert!(with_fast > 10);
        }
        // Another bed of the same size, or another margin, is searched afresh.
        let (c, r) = random_bed(500, 13);
        let (d, _) = random_bed(500, 14);
        let mut kept = NeighbourSearch::with_shell();
        for (x, m) in [(&c, 0.2), (&d, 0.2), (&d, 0.1), (&c, 0.1), (&c, -0.1)] {
            let want = NeighbourSearch::new().sphere_pairs(x, &r, m);
            assert_eq!(kept.sphere_pairs(x, &r, m), want);
        }
        assert_eq!(kept.shell_builds(), 4);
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
        // The larger bed above SPLIT_FROM: its spheres taken in two halves.
        for (n, seed) in [(500, 7), (5000, 8)] {
            let (c, r) = random_bed(n, seed);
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
            assert!(want.len() > n / 50);
        }
    }
}
