//! Fill-reducing orderings from the geometry of the unknowns: geometric nested dissection.
//!
//! A contact stiffness matrix is the graph of a packed bed in three dimensions. Its sparse
//! Cholesky factor fills in according to the elimination order, and approximate minimum
//! degree (faer's default), which looks at the graph one vertex at a time, leaves the large
//! fronts of a three-dimensional body to the end. Nested dissection orders by halves
//! instead: cut the particles in two at the median of the longest extent of their box, order
//! the two halves first (recursively) and the particles coupled across the cut (the
//! separator) last, so that eliminating one half never fills the other. The positions make
//! the cut free and balanced, and the separator is read off the matrix itself, so a pruned
//! pattern (only the closed contacts) gets the separators of its own graph.
//!
//! Measured on a 40,000-sphere bed at Z = 10.5 (120,000 unknowns, 2.1 million stored
//! entries; `cargo run --release -p grainpress-driver --example ordering`, one thread):
//! numeric factorisation 12.8 s against 38.6 s under minimum degree, factor 1.13 GB against
//! 1.95 GB, symbolic analysis 1.13 s for both orderings against 0.61 s. On small or regular
//! graphs minimum degree fills less, so Cholesky keeps whichever factor is smaller.

use grainpress_core::{Real, Vec3};

use crate::sparse::CscPattern;

/// Where the unknowns of a matrix sit in space: unknowns `block * k .. block * (k + 1)` belong
/// to node `k` at `points[k]` (the three displacements of a sphere at its centre). Unknowns
/// past `block * points.len()` have no place and are ordered last.
#[derive(Clone, Debug, PartialEq)]
pub struct NodeGeometry {
    /// Unknowns per node.
    pub block: usize,
    /// Position of each node.
    pub points: Vec<Vec3>,
}

/// Nodes from which Cholesky also tries nested dissection and keeps it if its factor is
/// smaller than minimum degree's. Measured on ballistically deposited beds at Z = 10.5
/// (`examples/ordering.rs` of the driver): the dissection's factor is 1.21 times minimum
/// degree's at 1,000 spheres, 0.92 at 2,000, 0.83 at 5,000 and 0.58 at 40,000; in the
/// 2,000-sphere default run, whose patterns hold only the closed contacts, it was never the
/// smaller one, and trying it doubled the time of the symbolic analyses (2.3 s against 1.0 s).
pub const MIN_NODES: usize = 3_000;

/// Parts at most this large are not cut further (their order is the order of the cut). At
/// 40,000 spheres, 16, 32 and 64 nodes give factors within a few per cent of each other;
/// 256 gives a third more fill.
const LEAF: usize = 32;

/// The nested-dissection ordering of the unknowns of the symmetric `pattern` (either
/// triangle, or both, stored): `order[new] = old`. Nodes are adjacent when any of their
/// unknowns share an entry.
pub fn nested_dissection(pattern: &CscPattern, geometry: &NodeGeometry) -> Vec<usize> {
    let (block, nodes) = (geometry.block.max(1), geometry.points.len());
    let placed = (block * nodes).min(pattern.n());
    let nodes = placed / block;
    let graph = node_graph(pattern, block, nodes);
    let mut order = Vec::with_capacity(nodes);
    let mut ids: Vec<usize> = (0..nodes).collect();
    let mut mark = vec![0u32; nodes];
    let mut stamp = 0;
    dissect(
        &mut ids,
        &geometry.points,
        &graph,
        &mut mark,
        &mut stamp,
        &mut order,
    );
    let mut unknowns: Vec<usize> = order
        .iter()
        .flat_map(|&k| block * k..block * (k + 1))
        .collect();
    unknowns.extend(block * nodes..pattern.n());
    unknowns
}

/// A node graph in compressed rows: the neighbours of node `k` are
/// `neighbours[start[k]..start[k + 1]]`.
struct Graph {
    start: Vec<usize>,
    neighbours: Vec<u32>,
}

/// The node graph of `pattern`.
fn node_graph(pattern: &CscPattern, block: usize, nodes: usize) -> Graph {
    let (cp, ri) = (pattern.col_ptr(), pattern.row_idx());
    let mut edges: Vec<(u32, u32)> = Vec::new();
    for c in 0..block * nodes {
        for &r in &ri[cp[c]..cp[c + 1]] {
            let (a, b) = (r / block, c / block);
            if r < block * nodes && a != b {
                edges.push((a as u32, b as u32));
                edges.push((b as u32, a as u32));
            }
        }
    }
    edges.sort_unstable();
    edges.dedup();
    let mut start = vec![0usize; nodes + 1];
    for &(a, _) in &edges {
        start[a as usize + 1] += 1;
    }
    for k in 0..nodes {
        start[k + 1] += start[k];
    }
    Graph {
        start,
        neighbours: edges.into_iter().map(|(_, b)| b).collect(),
    }
}

/// Orders `ids`: each half, then the nodes of the lower half coupled to the upper one (the
/// separator). `mark` and `stamp` tell the upper half's nodes.
fn dissect(
    ids: &mut [usize],
    points: &[Vec3],
    graph: &Graph,
    mark: &mut [u32],
    stamp: &mut u32,
    order: &mut Vec<usize>,
) {
    if ids.len() <= LEAF {
        order.extend_from_slice(ids);
        return;
    }
    let (mut lo, mut hi) = (Vec3::repeat(Real::INFINITY), Vec3::repeat(-Real::INFINITY));
    for &k in ids.iter() {
        lo = lo.inf(&points[k]);
        hi = hi.sup(&points[k]);
    }
    let axis = (hi - lo).imax();
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |a, b| points[*a][axis].total_cmp(&points[*b][axis]));
    *stamp += 1;
    for &k in &ids[mid..] {
        mark[k] = *stamp;
    }
    let (lower, upper) = ids.split_at_mut(mid);
    // The lower half's nodes without a neighbour in the upper half to the front.
    let mut interior = 0;
    for s in 0..lower.len() {
        let k = lower[s];
        let coupled = graph.neighbours[graph.start[k]..graph.start[k + 1]]
            .iter()
            .any(|&j| mark[j as usize] == *stamp);
        if !coupled {
            lower.swap(interior, s);
            interior += 1;
        }
    }
    let (interior, separator) = lower.split_at_mut(interior);
    dissect(interior, points, graph, mark, stamp, order);
    dissect(upper, points, graph, mark, stamp, order);
    order.extend_from_slice(separator);
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use grainpress_core::Mat3;

    use super::*;
    use crate::linear::{FaerCholesky, LinearSolver};

    /// Nodes on an `m`^3 lattice (jittered), each joined to its lattice neighbours by a
    /// spring `k (n n^T + I / 10)`, plus a small shift on the diagonal: the lower triangle of a 3 x 3
    /// block stiffness matrix, two extra unknowns coupled to the first node appended, and
    /// the node positions.
    fn lattice(m: usize) -> (Arc<CscPattern>, Vec<Real>, Vec<Vec3>) {
        let n = m * m * m;
        let points: Vec<Vec3> = (0..n)
            .map(|i| {
                let (x, y, z) = (i % m, (i / m) % m, i / (m * m));
                let j = ((i * 7919) % 1000) as Real / 5000.0;
                Vec3::new(x as Real + j, y as Real - j, z as Real + 0.5 * j)
            })
            .collect();
        let mut blocks = std::collections::BTreeMap::<(usize, usize), Mat3>::new();
        for i in 0..n {
            *blocks.entry((i, i)).or_insert(Mat3::zeros()) += Mat3::identity() * 1e-3;
            let (x, y, z) = (i % m, (i / m) % m, i / (m * m));
            for (ok, j) in [
                (x + 1 < m, i + 1),
                (y + 1 < m, i + m),
                (z + 1 < m, i + m * m),
            ] {
                if ok {
                    let d = (points[j] - points[i]).normalize();
                    let k = (d * d.transpose() + Mat3::identity() * 0.1) * (1.0 + (i % 7) as Real);
                    *blocks.entry((i, i)).or_insert(Mat3::zeros()) += k;
                    *blocks.entry((j, j)).or_insert(Mat3::zeros()) += k;
                    *blocks.entry((j, i)).or_insert(Mat3::zeros()) -= k;
                }
            }
        }
        let dim = 3 * n + 2;
        let extra = [3 * n, 3 * n + 1].map(|e| [(e, e, 4.0), (e, 0, 0.5)]);
        let (pattern, values) = lower_triangle(dim, &blocks, extra.as_flattened());
        (pattern, values, points)
    }

    #[test]
    fn the_ordering_is_a_permutation_keeping_each_nodes_unknowns_together() {
        let (pattern, _, points) = lattice(7);
        let order = nested_dissection(&pattern, &NodeGeometry { block: 3, points });
        let mut seen = order.clone();
        seen.sort_unstable();
        assert_eq!(seen, (0..pattern.n()).collect::<Vec<_>>());
        for b in order[..pattern.n() - 2].chunks_exact(3) {
            assert_eq!((b[0] % 3, b[1], b[2]), (0, b[0] + 1, b[0] + 2));
        }
        assert_eq!(order[pattern.n() - 2..], [pattern.n() - 2, pattern.n() - 1]);
    }

    /// The lower triangle of the matrix of 3 x 3 `blocks` (block row >= block column) and
    /// of the `extra` entries, in a pattern of dimension `dim`.
    fn lower_triangle(
        dim: usize,
        blocks: &std::collections::BTreeMap<(usize, usize), Mat3>,
        extra: &[(usize, usize, Real)],
    ) -> (Arc<CscPattern>, Vec<Real>) {
        let mut entries = extra.to_vec();
        for (&(bi, bj), b) in blocks {
            for r in 0..3 {
                for c in 0..3 {
                    if 3 * bi + r >= 3 * bj + c {
                        entries.push((3 * bi + r, 3 * bj + c, b[(r, c)]));
                    }
                }
            }
        }
        let pattern = CscPattern::from_entries(dim, entries.iter().map(|e| (e.0, e.1)).collect());
        let mut values = vec![0.0; pattern.nnz()];
        for &(r, c, v) in &entries {
            values[pattern.find(r, c).unwrap()] += v;
        }
        (pattern, values)
    }

    /// Factor entries and solution of `pattern` under faer's Cholesky.
    fn factorise(pattern: &Arc<CscPattern>, values: &[Real]) -> (usize, Vec<Real>, u64) {
        let rhs: Vec<Real> = (0..pattern.n())
            .map(|i| ((i * 31) % 17) as Real - 8.0)
            .collect();
        let mut chol = FaerCholesky::default();
        chol.analyze(pattern).unwrap();
        chol.factor(values).unwrap();
        let mut x = rhs.clone();
        chol.solve(&mut x).unwrap();
        let mut ax = vec![0.0; rhs.len()];
        pattern.matvec(values, &x, &mut ax, true);
        let residual = ax
            .iter()
            .zip(&rhs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        assert!(residual < 1e-9, "residual {residual:e}");
        (chol.factor_entries(), x, chol.counters().dissected)
    }

    #[test]
    fn on_a_regular_lattice_minimum_degree_is_kept_and_solves_the_same() {
        // A lattice is where minimum degree does well at this size: the dissection is
        // tried and dropped.
        let (pattern, values, points) = lattice(14);
        let geometric = pattern
            .clone()
            .with_geometry(Arc::new(NodeGeometry { block: 3, points }));
        let (fill, x, _) = factorise(&pattern, &values);
        let (fill_geo, x_geo, dissected) = factorise(&geometric, &values);
        assert_eq!((fill_geo, dissected), (fill, 0));
        assert_eq!(x, x_geo);
    }

    #[test]
    fn on_a_deposited_bed_nested_dissection_is_kept_with_less_fill() {
        // 4,000 spheres deposited in a die, each joined to the neighbours within 0.75 radii
        // (Z above 9, as in a jammed bed).
        let cfg: grainpress_packing::DepositionConfig = toml::from_str(
            "count = 4000\ndie_radius = 2.5e-3\nseed = 3\n\
             radius = { distribution = \"monodisperse\", value = 1.25e-4 }",
        )
        .unwrap();
        let bed = grainpress_packing::deposit(&cfg).unwrap();
        let pairs = grainpress_geom::NeighbourSearch::new().sphere_pairs(
            &bed.centers,
            &bed.radii,
            0.75 * 1.25e-4,
        );
        let (n, points) = (bed.centers.len(), bed.centers);
        assert!(
            pairs.len() > 9 * n / 2,
            "Z = {}",
            2.0 * pairs.len() as Real / n as Real
        );
        let mut blocks = std::collections::BTreeMap::<(usize, usize), Mat3>::new();
        for i in 0..n {
            blocks.insert((i, i), Mat3::identity() * 1e-3);
        }
        for &[a, b] in &pairs {
            let (i, j) = (a.max(b) as usize, a.min(b) as usize);
            let d = (points[i] - points[j]).normalize();
            let k = d * d.transpose() + Mat3::identity() * 0.1;
            *blocks.get_mut(&(i, i)).unwrap() += k;
            *blocks.get_mut(&(j, j)).unwrap() += k;
            *blocks.entry((i, j)).or_insert(Mat3::zeros()) -= k;
        }
        let (pattern, values) = lower_triangle(3 * n, &blocks, &[]);
        let geometric = pattern
            .clone()
            .with_geometry(Arc::new(NodeGeometry { block: 3, points }));
        let (fill, x, _) = factorise(&pattern, &values);
        let (fill_geo, x_geo, dissected) = factorise(&geometric, &values);
        assert!(
            (fill_geo as Real) < 0.9 * fill as Real,
            "factor entries: {fill_geo} dissected, {fill} minimum degree"
        );
        assert_eq!(dissected, 1);
        let apart = x
            .iter()
            .zip(&x_geo)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, Real::max);
        let size = x.iter().map(|a| a.abs()).fold(0.0, Real::max);
        assert!(
            apart < 1e-9 * size,
            "solutions differ by {apart:e} of {size:e}"
        );
    }
}
