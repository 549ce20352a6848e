//! A growing set of immobile spheres with rigid walls, queried by moving spheres.
//!
//! Sequential deposition needs two questions answered many times while the bed grows one
//! sphere at a time: "which frozen body does a sphere moving along a straight line touch
//! first?" ([`FrozenSpheres::first_hit`]) and "which frozen spheres could a sphere touch
//! anywhere within this ball?" ([`FrozenSpheres::spheres_within`]). The spheres live in a
//! parry3d bounding-volume hierarchy that supports incremental insertion (SAH-guided, with
//! tree rotations), so a frozen sphere is never re-inserted or moved. Exact sphere and wall
//! geometry is evaluated here, on the candidates the tree returns.

use grainpress_core::{Real, Vec3};
use parry3d_f64::bounding_volume::{Aabb, BoundingVolume};
use parry3d_f64::math::Point;
use parry3d_f64::partitioning::{Bvh, BvhNode, TraversalAction};

use crate::GeomError;
use crate::wall::{Wall, WallShape};

/// A body a moving sphere can touch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Body {
    /// Frozen sphere, by insertion index.
    Sphere(u32),
    /// Wall, by index in [`FrozenSpheres::walls`].
    Wall(u32),
}

/// First contact of a moving sphere.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance travelled along the (unit) direction until contact, >= 0.
    pub distance: Real,
    /// The body touched.
    pub body: Body,
    /// Unit contact normal at contact, pointing from the body towards the moving sphere.
    pub normal: Vec3,
}

/// Frozen spheres (insert only) plus a fixed set of rigid walls.
#[derive(Clone, Default)]
pub struct FrozenSpheres {
    centers: Vec<Vec3>,
    radii: Vec<Real>,
    walls: Vec<Wall>,
    bvh: Bvh,
    top: Real,
    max_radius: Real,
}

impl std::fmt::Debug for FrozenSpheres {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrozenSpheres")
            .field("len", &self.centers.len())
            .field("walls", &self.walls)
            .field("top", &self.top)
            .finish()
    }
}

/// Relative depth below which a sphere only grazes another along its path: a grazing contact
/// would overlap by less than this fraction of the combined radius, and is not a hit.
const GRAZE: Real = 1e-12;

impl FrozenSpheres {
    /// An empty set bounded by `walls`.
    pub fn new(walls: Vec<Wall>) -> Self {
        Self {
            walls,
            top: Real::NEG_INFINITY,
            ..Self::default()
        }
    }

    /// Freezes a sphere and returns its index.
    pub fn insert(&mut self, center: Vec3, radius: Real) -> Result<u32, GeomError> {
        let index = self.centers.len();
        if !(radius.is_finite() && radius > 0.0 && center.iter().all(|x| x.is_finite())) {
            return Err(GeomError::InvalidSphere {
                index,
                center,
                radius,
            });
        }
        let id = u32::try_from(index).map_err(|_| GeomError::TooManySpheres { count: index })?;
        let h = Vec3::repeat(radius);
        self.bvh.insert(
            Aabb::new(Point::from(center - h), Point::from(center + h)),
            id,
        );
        self.centers.push(center);
        self.radii.push(radius);
        self.top = self.top.max(center.z + radius);
        self.max_radius = self.max_radius.max(radius);
        Ok(id)
    }

    /// Number of frozen spheres.
    pub fn len(&self) -> usize {
        self.centers.len()
    }

    /// Whether no sphere is frozen yet.
    pub fn is_empty(&self) -> bool {
        self.centers.is_empty()
    }

    /// Centres of the frozen spheres, in insertion order.
    pub fn centers(&self) -> &[Vec3] {
        &self.centers
    }

    /// Radii of the frozen spheres, in insertion order.
    pub fn radii(&self) -> &[Real] {
        &self.radii
    }

    /// The walls.
    pub fn walls(&self) -> &[Wall] {
        &self.walls
    }

    /// Highest point of any frozen sphere, `max(z + r)`; minus infinity when empty.
    pub fn top(&self) -> Real {
        self.top
    }

    /// Largest frozen radius (0 when empty).
    pub fn max_radius(&self) -> Real {
        self.max_radius
    }

    /// Appends to `out` every frozen sphere `k` with `|x_k - center| < reach + r_k`, i.e.
    /// every sphere that reaches into the ball of radius `reach` around `center`. The order is
    /// that of the tree traversal (deterministic for a given insertion sequence).
    pub fn spheres_within(&self, center: &Vec3, reach: Real, out: &mut Vec<u32>) {
        let p = Point::from(*center);
        let reach2 = reach * reach;
        self.bvh.traverse(|node: &BvhNode| {
            if aabb_distance_squared(node, &p) >= reach2 {
                return TraversalAction::Prune;
            }
            if let Some(id) = node.leaf_data() {
                let k = id as usize;
                let rr = reach + self.radii[k];
                if (self.centers[k] - center).norm_squared() < rr * rr {
                    out.push(id);
                }
            }
            TraversalAction::Continue
        });
    }

    /// First body (frozen sphere or wall) touched by a sphere of `radius` whose centre moves
    /// from `center` along the unit vector `dir` by at most `max_dist`.
    ///
    /// A body already touching the sphere counts as hit at distance 0 only if the motion goes
    /// into it; a body the sphere merely grazes (overlap below 1e-12 of the radii) is not hit.
    /// Ties are broken by body order (spheres by index, then walls).
    pub fn first_hit(
        &self,
        center: &Vec3,
        radius: Real,
        dir: &Vec3,
        max_dist: Real,
    ) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut consider = |hit: Hit| {
            let better = match &best {
                None => true,
                Some(b) => {
                    hit.distance < b.distance || (hit.distance == b.distance && hit.body < b.body)
                }
            };
            if better {
                best = Some(hit);
            }
        };
        // Spheres: the swept AABB of the moving sphere against the tree.
        let end = center + dir * max_dist;
        let h = Vec3::repeat(radius);
        let swept = Aabb::new(
            Point::from(center.inf(&end) - h),
            Point::from(center.sup(&end) + h),
        );
        self.bvh.traverse(|node: &BvhNode| {
            if !node.aabb().intersects(&swept) {
                return TraversalAction::Prune;
            }
            if let Some(k) = node.leaf_data() {
                let xk = self.centers[k as usize];
                let rho = radius + self.radii[k as usize];
                if let Some(t) = ray_sphere_entry(center, dir, &xk, rho, max_dist) {
                    let normal = (center + dir * t - xk).normalize();
                    consider(Hit {
                        distance: t,
                        body: Body::Sphere(k),
                        normal,
                    });
                }
            }
            TraversalAction::Continue
        });
        for (k, wall) in self.walls.iter().enumerate() {
            if let Some(t) = ray_wall_entry(wall, center, radius, dir, max_dist) {
                let normal = wall.normal_at(&(center + dir * t));
                consider(Hit {
                    distance: t,
                    body: Body::Wall(k as u32),
                    normal,
                });
            }
        }
        best
    }
}

/// Squared distance from `p` to the AABB of a tree node (0 inside).
fn aabb_distance_squared(node: &BvhNode, p: &Point<Real>) -> Real {
    let (lo, hi) = (node.mins(), node.maxs());
    let mut d2 = 0.0;
    for k in 0..3 {
        let e = (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0);
        d2 += e * e;
    }
    d2
}

/// Distance `t` in `[0, max_dist]` at which a point moving from `c` along unit `dir` enters
/// the ball of radius `rho` around `x`.
fn ray_sphere_entry(c: &Vec3, dir: &Vec3, x: &Vec3, rho: Real, max_dist: Real) -> Option<Real> {
    let d = c - x;
    let b = d.dot(dir);
    let cc = d.norm_squared() - rho * rho;
    let disc = b * b - cc;
    // disc = rho^2 - (distance from x to the line)^2: at most a grazing contact.
    if disc <= 2.0 * rho * rho * GRAZE {
        return None;
    }
    let s = disc.sqrt();
    let (t_in, t_out) = (-b - s, -b + s);
    if t_out <= 0.0 {
        return None;
    }
    if t_in >= 0.0 {
        return (t_in <= max_dist).then_some(t_in);
    }
    // Already touching (or overlapping by rounding): a hit only when moving inwards.
    (b < 0.0).then_some(0.0)
}

/// Distance at which a sphere of `radius` moving from `c` along unit `dir` touches `wall`.
fn ray_wall_entry(wall: &Wall, c: &Vec3, radius: Real, dir: &Vec3, max_dist: Real) -> Option<Real> {
    match wall.shape {
        WallShape::Plane { normal, .. } => {
            let gap = wall.signed_distance(c) - radius;
            let rate = dir.dot(&normal);
            if rate >= 0.0 {
                return None;
            }
            let t = (gap / -rate).max(0.0);
            (t <= max_dist).then_some(t)
        }
        WallShape::CylinderInside { radius: rd } => {
            let rc = rd - radius;
            let (px, py, dx, dy) = (c.x, c.y, dir.x, dir.y);
            let a = dx * dx + dy * dy;
            if a <= 0.0 {
                return None;
            }
            let b = px * dx + py * dy;
            let cc = px * px + py * py - rc * rc;
            if cc >= 0.0 {
                // On or outside the allowed circle: touching; a hit when moving outwards.
                return (b > 0.0).then_some(0.0);
            }
            let t = (-b + (b * b - a * cc).sqrt()) / a;
            (t <= max_dist).then_some(t.max(0.0))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn die_walls(rd: Real) -> Vec<Wall> {
        vec![
            Wall::plane("floor", Vec3::zeros(), Vec3::z()),
            Wall::cylinder_inside("die", rd),
        ]
    }

    /// Marches the moving sphere in tiny steps and reports the first step that overlaps.
    fn brute_first_hit(
        set: &FrozenSpheres,
        c: &Vec3,
        r: Real,
        dir: &Vec3,
        max_dist: Real,
    ) -> Option<Real> {
        let steps = 20_000;
        for s in 0..=steps {
            let t = max_dist * s as Real / steps as Real;
            let p = c + dir * t;
            let hit_sphere = set
                .centers()
                .iter()
                .zip(set.radii())
                .any(|(x, &rk)| (p - x).norm() < r + rk);
            let hit_wall = set.walls().iter().any(|w| w.signed_distance(&p) < r);
            if hit_sphere || hit_wall {
                return Some(t);
            }
        }
        None
    }

    #[test]
    fn first_hit_agrees_with_marching() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rd = 10.0;
        let mut set = FrozenSpheres::new(die_walls(rd));
        while set.len() < 200 {
            let r = rng.random_range(0.5..1.5);
            let c = Vec3::new(
                rng.random_range(-7.0..7.0),
                rng.random_range(-7.0..7.0),
                rng.random_range(r..8.0),
            );
            let free = set
                .centers()
                .iter()
                .zip(set.radii())
                .all(|(x, &rk)| (c - x).norm() > r + rk);
            if free && c.xy().norm() < rd - r {
                set.insert(c, r).unwrap();
            }
        }
        let mut checked = 0;
        for _ in 0..200 {
            let r = rng.random_range(0.5..1.5);
            let c = Vec3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                12.0,
            );
            let dir = Vec3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                -1.0,
            )
            .normalize();
            let fast = set.first_hit(&c, r, &dir, 30.0);
            let slow = brute_first_hit(&set, &c, r, &dir, 30.0);
            match (fast, slow) {
                (Some(h), Some(t)) => {
                    assert!(
                        (h.distance - t).abs() < 2.0 * 30.0 / 20_000.0,
                        "{h:?} vs {t}"
                    );
                    let p = c + dir * h.distance;
                    for (x, &rk) in set.centers().iter().zip(set.radii()) {
                        assert!((p - x).norm() - r - rk > -1e-9);
                    }
                    checked += 1;
                }
                (None, None) => {}
                other => panic!("disagreement {other:?}"),
            }
        }
        assert!(checked > 150);
    }

    #[test]
    fn vertical_fall_lands_on_top_of_a_sphere_or_the_floor() {
        let mut set = FrozenSpheres::new(die_walls(5.0));
        assert!(set.is_empty());
        set.insert(Vec3::new(0.0, 0.0, 1.0), 1.0).unwrap();
        let down = -Vec3::z();
        let h = set
            .first_hit(&Vec3::new(0.0, 0.0, 10.0), 1.0, &down, 20.0)
            .unwrap();
        assert_eq!(h.body, Body::Sphere(0));
        assert!((h.distance - 7.0).abs() < 1e-12);
        assert!((h.normal - Vec3::z()).norm() < 1e-12);
        let h = set
            .first_hit(&Vec3::new(3.0, 0.0, 10.0), 1.0, &down, 20.0)
            .unwrap();
        assert_eq!(h.body, Body::Wall(0));
        assert!((h.distance - 9.0).abs() < 1e-12);
        // A sphere resting on the equator of another grazes it when falling: no hit.
        let h = set
            .first_hit(&Vec3::new(2.0, 0.0, 1.0), 1.0, &down, 20.0)
            .unwrap();
        assert_eq!(h.body, Body::Wall(0));
        // Moving sideways into the die wall.
        let h = set
            .first_hit(&Vec3::new(3.0, 0.0, 3.0), 1.0, &Vec3::x(), 20.0)
            .unwrap();
        assert_eq!(h.body, Body::Wall(1));
        assert!((h.distance - 1.0).abs() < 1e-12);
        assert_eq!(set.top(), 2.0);
        let mut near = Vec::new();
        set.spheres_within(&Vec3::new(0.0, 0.0, 2.5), 0.6, &mut near);
        assert_eq!(near, vec![0]);
        near.clear();
        set.spheres_within(&Vec3::new(0.0, 0.0, 2.5), 0.4, &mut near);
        assert!(near.is_empty());
    }

    #[test]
    fn insert_rejects_bad_spheres() {
        let mut set = FrozenSpheres::new(Vec::new());
        let err = set.insert(Vec3::new(0.0, Real::NAN, 0.0), 1.0).unwrap_err();
        assert!(err.to_string().contains("sphere 0"), "{err}");
        assert!(set.insert(Vec3::zeros(), -1.0).is_err());
        assert!(set.insert(Vec3::zeros(), 1.0).is_ok());
    }
}
