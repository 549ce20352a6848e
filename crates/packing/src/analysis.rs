//! Measures of a bed: height, relative density, bulk packing fraction, near-wall profile.
//!
//! Packing fractions are true volume fractions of a region, not counts of centres: each
//! sphere contributes the part of its volume inside the region. Regions are coaxial
//! cylinders or annuli cut by two horizontal planes. A sphere fully inside or outside is
//! exact; a sphere cut only by the planes is an exact spherical segment; a sphere cut by a
//! cylinder is integrated over height, the slice at each height being the exact lens-shaped
//! intersection of two discs, with 16-point Gauss-Legendre quadrature on four sub-intervals
//! between the heights where the slice becomes tangent to the cylinder (error below 1e-7 of
//! a sphere volume).
//!
//! The bulk region keeps 4 mean radii from the die wall, the floor and the top surface. The
//! top of a deposited bed is rough, so its height is taken as the mean, over square columns
//! of side 4 mean radii (those whose centre is at least one column side inside the die), of
//! the highest sphere top in the column; using `H0 = max(z + r)` instead would let the
//! region reach into the loose top layer.

use std::f64::consts::PI;
use std::sync::OnceLock;

use grainpress_core::{Real, Vec3};

use crate::PackingError;
use crate::deposit::Packing;

/// Offset of the bulk region from the walls, the floor and the top surface, in mean radii.
pub const BULK_OFFSET_RADII: Real = 4.0;

/// Height `H0 = max(z + r)` (0 for an empty bed).
pub fn bed_height(centers: &[Vec3], radii: &[Real]) -> Real {
    centers
        .iter()
        .zip(radii)
        .map(|(c, r)| c.z + r)
        .fold(0.0, Real::max)
}

/// Relative density `sum(4/3 pi r^3) / (pi R_d^2 H)`.
pub fn relative_density(radii: &[Real], die_radius: Real, height: Real) -> Real {
    let v: Real = radii.iter().map(|r| sphere_volume(*r)).sum();
    v / (PI * die_radius * die_radius * height)
}

/// Mean height of the top surface (see the module documentation).
pub fn surface_height(centers: &[Vec3], radii: &[Real], die_radius: Real) -> Real {
    if centers.is_empty() {
        return 0.0;
    }
    let side = 4.0 * mean(radii);
    let cells = (die_radius / side).ceil() as i64;
    let width = (2 * cells) as usize;
    let mut top = vec![Real::NEG_INFINITY; width * width];
    for (c, r) in centers.iter().zip(radii) {
        let ix = ((c.x / side).floor() as i64 + cells).clamp(0, 2 * cells - 1) as usize;
        let iy = ((c.y / side).floor() as i64 + cells).clamp(0, 2 * cells - 1) as usize;
        let t = &mut top[ix * width + iy];
        *t = t.max(c.z + r);
    }
    let (mut sum, mut n) = (0.0, 0usize);
    for ix in 0..width {
        for iy in 0..width {
            let cx = (ix as Real - cells as Real + 0.5) * side;
            let cy = (iy as Real - cells as Real + 0.5) * side;
            let t = top[ix * width + iy];
            if cx.hypot(cy) <= die_radius - side && t.is_finite() {
                sum += t;
                n += 1;
            }
        }
    }
    if n == 0 {
        bed_height(centers, radii)
    } else {
        sum / n as Real
    }
}

/// A coaxial cylinder `rho < radius`, `z_min < z < z_max`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BulkRegion {
    /// Radius of the core cylinder, metres.
    pub radius: Real,
    /// Bottom of the region, metres.
    pub z_min: Real,
    /// Top of the region, metres.
    pub z_max: Real,
}

/// The bulk region of a bed: [`BULK_OFFSET_RADII`] mean radii from wall, floor and top.
pub fn bulk_region(
    centers: &[Vec3],
    radii: &[Real],
    die_radius: Real,
) -> Result<BulkRegion, PackingError> {
    if centers.is_empty() || centers.len() != radii.len() {
        return Err(PackingError::Analysis {
            message: format!(
                "a bed needs as many centres as radii and at least one sphere ({} centres, {} radii)",
                centers.len(),
                radii.len()
            ),
        });
    }
    let off = BULK_OFFSET_RADII * mean(radii);
    let region = BulkRegion {
        radius: die_radius - off,
        z_min: off,
        z_max: surface_height(centers, radii, die_radius) - off,
    };
    if region.radius <= 0.0 || region.z_max <= region.z_min {
        return Err(PackingError::Analysis {
            message: format!(
                "the bed is too small for a bulk region {BULK_OFFSET_RADII} mean radii from its \
                 boundaries (core radius {:e} m, heights {:e} to {:e} m)",
                region.radius, region.z_min, region.z_max
            ),
        });
    }
    Ok(region)
}

/// Volume fraction of spheres inside `region`.
pub fn packing_fraction_in(centers: &[Vec3], radii: &[Real], region: &BulkRegion) -> Real {
    let v: Real = centers
        .iter()
        .zip(radii)
        .map(|(c, &r)| volume_in_cylinder_slab(c, r, region.radius, region.z_min, region.z_max))
        .sum();
    v / (PI * region.radius * region.radius * (region.z_max - region.z_min))
}

/// Packing fraction of the bulk region ([`bulk_region`]).
pub fn bulk_packing_fraction(
    centers: &[Vec3],
    radii: &[Real],
    die_radius: Real,
) -> Result<Real, PackingError> {
    let region = bulk_region(centers, radii, die_radius)?;
    Ok(packing_fraction_in(centers, radii, &region))
}

/// One annulus of the near-wall profile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProfileBin {
    /// Inner edge: distance from the die wall, metres.
    pub distance_min: Real,
    /// Outer edge: distance from the die wall, metres.
    pub distance_max: Real,
    /// Volume fraction of spheres in the annulus (restricted to the bulk heights).
    pub packing_fraction: Real,
}

/// Packing fraction against distance from the die wall, in annuli of `bin_width` out to
/// `max_distance`, over the heights of the bulk region (away from floor and top).
pub fn radial_profile(
    centers: &[Vec3],
    radii: &[Real],
    die_radius: Real,
    bin_width: Real,
    max_distance: Real,
) -> Result<Vec<ProfileBin>, PackingError> {
    let region = bulk_region(centers, radii, die_radius)?;
    if !(bin_width > 0.0 && max_distance >= bin_width && max_distance < die_radius) {
        return Err(PackingError::Analysis {
            message: format!(
                "radial profile needs 0 < bin_width ({bin_width:e}) <= max_distance \
                 ({max_distance:e}) < die_radius ({die_radius:e})"
            ),
        });
    }
    let bins = (max_distance / bin_width).round().max(1.0) as usize;
    let edges: Vec<Real> = (0..=bins).map(|i| i as Real * bin_width).collect();
    let mut inside = vec![0.0; bins + 1]; // sphere volume within R_d - edge
    for (c, &r) in centers.iter().zip(radii) {
        for (k, e) in edges.iter().enumerate() {
            inside[k] += volume_in_cylinder_slab(c, r, die_radius - e, region.z_min, region.z_max);
        }
    }
    let h = region.z_max - region.z_min;
    Ok((0..bins)
        .map(|k| {
            let (ro, ri) = (die_radius - edges[k], die_radius - edges[k + 1]);
            ProfileBin {
                distance_min: edges[k],
                distance_max: edges[k + 1],
                packing_fraction: (inside[k] - inside[k + 1]) / (PI * (ro * ro - ri * ri) * h),
            }
        })
        .collect())
}

impl Packing {
    /// [`bulk_packing_fraction`] of this bed.
    pub fn bulk_packing_fraction(&self) -> Result<Real, PackingError> {
        bulk_packing_fraction(&self.centers, &self.radii, self.die_radius)
    }

    /// [`radial_profile`] of this bed.
    pub fn radial_profile(
        &self,
        bin_width: Real,
        max_distance: Real,
    ) -> Result<Vec<ProfileBin>, PackingError> {
        radial_profile(
            &self.centers,
            &self.radii,
            self.die_radius,
            bin_width,
            max_distance,
        )
    }

    /// Mean radius of the bed.
    pub fn mean_radius(&self) -> Real {
        mean(&self.radii)
    }
}

fn mean(x: &[Real]) -> Real {
    if x.is_empty() {
        0.0
    } else {
        x.iter().sum::<Real>() / x.len() as Real
    }
}

fn sphere_volume(r: Real) -> Real {
    4.0 / 3.0 * PI * r * r * r
}

/// Volume of the sphere `(c, r)` inside the cylinder `rho < radius`, `z0 < z < z1`.
pub fn volume_in_cylinder_slab(c: &Vec3, r: Real, radius: Real, z0: Real, z1: Real) -> Real {
    let ta = (z0 - c.z).max(-r);
    let tb = (z1 - c.z).min(r);
    if ta >= tb || radius <= 0.0 {
        return 0.0;
    }
    let d = c.x.hypot(c.y);
    if d + r <= radius {
        let prim = |t: Real| r * r * t - t * t * t / 3.0;
        return PI * (prim(tb) - prim(ta));
    }
    if d >= radius + r {
        return 0.0;
    }
    let mut cuts = vec![ta, tb];
    for a in [(radius - d).abs(), radius + d] {
        if a < r {
            let t = (r * r - a * a).sqrt();
            for s in [-t, t] {
                if s > ta && s < tb {
                    cuts.push(s);
                }
            }
        }
    }
    cuts.sort_by(Real::total_cmp);
    let (nodes, weights) = gauss_legendre_16();
    let mut v = 0.0;
    for w in cuts.windows(2) {
        let pieces = 4;
        let h = (w[1] - w[0]) / pieces as Real;
        for p in 0..pieces {
            let lo = w[0] + p as Real * h;
            for (x, wt) in nodes.iter().zip(weights) {
                let t = lo + 0.5 * h * (x + 1.0);
                let a = (r * r - t * t).max(0.0).sqrt();
                v += 0.5 * h * wt * lens_area(a, radius, d);
            }
        }
    }
    v
}

/// Area of the intersection of discs of radii `a` and `b` whose centres are `d` apart.
fn lens_area(a: Real, b: Real, d: Real) -> Real {
    if a <= 0.0 || b <= 0.0 || d >= a + b {
        return 0.0;
    }
    if d <= (a - b).abs() {
        let m = a.min(b);
        return PI * m * m;
    }
    let ca = ((d * d + a * a - b * b) / (2.0 * d * a)).clamp(-1.0, 1.0);
    let cb = ((d * d + b * b - a * a) / (2.0 * d * b)).clamp(-1.0, 1.0);
    let k = ((-d + a + b) * (d + a - b) * (d - a + b) * (d + a + b))
        .max(0.0)
        .sqrt();
    a * a * ca.acos() + b * b * cb.acos() - 0.5 * k
}

/// Nodes and weights of 16-point Gauss-Legendre quadrature on [-1, 1].
fn gauss_legendre_16() -> &'static (Vec<Real>, Vec<Real>) {
    static RULE: OnceLock<(Vec<Real>, Vec<Real>)> = OnceLock::new();
    RULE.get_or_init(|| {
        let n = 16;
        let mut nodes = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for i in 0..n {
            // Newton on P_n from the Chebyshev-like initial guess.
            let mut x = (PI * (i as Real + 0.75) / (n as Real + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as Real * x * p1 - (k - 1) as Real * p0) / k as Real;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as Real * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            nodes.push(x);
            weights.push(2.0 / ((1.0 - x * x) * dp * dp));
        }
        (nodes, weights)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadrature_rule_integrates_polynomials() {
        let (x, w) = gauss_legendre_16();
        assert!((w.iter().sum::<Real>() - 2.0).abs() < 1e-14);
        let i: Real = x.iter().zip(w).map(|(x, w)| w * x.powi(30)).sum();
        assert!((i - 2.0 / 31.0).abs() < 1e-14);
    }

    #[test]
    fn sphere_volume_in_cylinder_slab_matches_closed_forms() {
        let c = Vec3::new(0.3, 0.4, 0.0); // d = 0.5
        let r = 1.0;
        let full = sphere_volume(r);
        assert!((volume_in_cylinder_slab(&c, r, 10.0, -5.0, 5.0) - full).abs() < 1e-14);
        // Half space z > 0.
        assert!((volume_in_cylinder_slab(&c, r, 10.0, 0.0, 5.0) - 0.5 * full).abs() < 1e-14);
        assert_eq!(volume_in_cylinder_slab(&c, r, 0.2, 1.5, 5.0), 0.0);
        // Centre on the surface of a huge cylinder: half the sphere (flat-wall limit).
        let rr = 1e4;
        let on = Vec3::new(rr, 0.0, 0.0);
        let half = volume_in_cylinder_slab(&on, r, rr, -5.0, 5.0);
        assert!((half / full - 0.5).abs() < 1e-4, "{}", half / full);
        // Complementary pieces add up, through the quadrature branch.
        let inner = volume_in_cylinder_slab(&c, r, 0.9, -0.2, 0.7);
        let all = volume_in_cylinder_slab(&c, r, 10.0, -0.2, 0.7);
        let ring = all - inner;
        // Monte-Carlo-free check: a cylinder through the sphere centre axis (d = 0) is exact.
        let axis = Vec3::zeros();
        let a = 0.6;
        let v = volume_in_cylinder_slab(&axis, r, a, -5.0, 5.0);
        let h = (r * r - a * a).sqrt();
        let exact = PI * a * a * 2.0 * h + 2.0 * PI * (r - h).powi(2) * (3.0 * r - (r - h)) / 3.0;
        assert!((v - exact).abs() < 1e-7 * full, "{v} vs {exact}");
        assert!(ring > 0.0 && inner > 0.0);
    }

    #[test]
    fn fraction_of_a_simple_cubic_lattice() {
        // Simple cubic lattice of touching unit spheres: fraction pi/6 in any big region.
        let mut c = Vec::new();
        for i in -12..=12 {
            for j in -12..=12 {
                for k in 0..25 {
                    c.push(Vec3::new(
                        2.0 * i as Real,
                        2.0 * j as Real,
                        1.0 + 2.0 * k as Real,
                    ));
                }
            }
        }
        let r = vec![1.0; c.len()];
        let region = BulkRegion {
            radius: 16.0,
            z_min: 6.0,
            z_max: 40.0,
        };
        let f = packing_fraction_in(&c, &r, &region);
        assert!((f - PI / 6.0).abs() < 0.01, "{f}");
        assert!((bed_height(&c, &r) - 50.0).abs() < 1e-12);
    }
}
