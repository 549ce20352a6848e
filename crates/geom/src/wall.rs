//! Rigid walls: planes and the inside of a cylinder around the z axis.
//!
//! A wall bounds the domain the particles live in. Its signed distance is positive inside
//! the domain; its gradient is the unit normal pointing into the domain, which is also the
//! direction of the force a wall exerts on a particle touching it.

use grainpress_core::{Mat3, Real, Vec3};
use serde::{Deserialize, Serialize};

/// The shape of a rigid wall.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum WallShape {
    /// A plane through `point` whose unit `normal` points into the domain.
    Plane {
        /// Any point of the plane.
        point: Vec3,
        /// Unit normal pointing into the domain.
        normal: Vec3,
    },
    /// The inside of a circular cylinder of `radius` around the z axis (x = y = 0).
    CylinderInside {
        /// Radius of the cylinder, in metres.
        radius: Real,
    },
}

/// A named rigid wall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Name used in outputs (`punch`, `bottom`, `die`, ...).
    pub name: String,
    /// Geometry of the wall.
    pub shape: WallShape,
}

impl Wall {
    /// A plane wall; `normal` is normalised here.
    pub fn plane(name: impl Into<String>, point: Vec3, normal: Vec3) -> Self {
        Self {
            name: name.into(),
            shape: WallShape::Plane {
                point,
                normal: normal.normalize(),
            },
        }
    }

    /// The inside of a cylinder of `radius` around the z axis.
    pub fn cylinder_inside(name: impl Into<String>, radius: Real) -> Self {
        Self {
            name: name.into(),
            shape: WallShape::CylinderInside { radius },
        }
    }

    /// Signed distance from `p` to the wall, positive inside the domain.
    #[inline]
    pub fn signed_distance(&self, p: &Vec3) -> Real {
        match self.shape {
            WallShape::Plane { point, normal } => (p - point).dot(&normal),
            WallShape::CylinderInside { radius } => radius - radial(p),
        }
    }

    /// Unit normal into the domain at the point of the wall closest to `p`: the gradient of
    /// [`Wall::signed_distance`]. On the cylinder axis any radial direction would do; +x is
    /// returned.
    #[inline]
    pub fn normal_at(&self, p: &Vec3) -> Vec3 {
        match self.shape {
            WallShape::Plane { normal, .. } => normal,
            WallShape::CylinderInside { .. } => {
                let rho = radial(p);
                if rho > 0.0 {
                    Vec3::new(-p.x / rho, -p.y / rho, 0.0)
                } else {
                    -Vec3::x()
                }
            }
        }
    }

    /// Hessian of [`Wall::signed_distance`] at `p` (zero for a plane).
    pub fn distance_hessian(&self, p: &Vec3) -> Mat3 {
        match self.shape {
            WallShape::Plane { .. } => Mat3::zeros(),
            WallShape::CylinderInside { .. } => {
                let rho = radial(p);
                if rho == 0.0 {
                    return Mat3::zeros();
                }
                let er = Vec3::new(p.x / rho, p.y / rho, 0.0);
                let pxy = Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0);
                -(pxy - er * er.transpose()) / rho
            }
        }
    }

    /// Point of the wall closest to `p`.
    pub fn closest_point(&self, p: &Vec3) -> Vec3 {
        p - self.normal_at(p) * self.signed_distance(p)
    }

    /// Moves a plane wall by `offset` (no effect on a cylinder, which only changes radius).
    pub fn translate(&mut self, offset: &Vec3) {
        if let WallShape::Plane { point, .. } = &mut self.shape {
            *point += offset;
        }
    }
}

/// Distance of `p` from the z axis. A plain square root: `hypot`'s guard against overflow
/// costs three times as much, and the walls are evaluated for every wall contact at every
/// relaxation iteration (8 % of a 1,000-sphere run's samples), at coordinates far from
/// overflow.
#[inline]
fn radial(p: &Vec3) -> Real {
    (p.x * p.x + p.y * p.y).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_distance_and_normal() {
        let w = Wall::plane("bottom", Vec3::zeros(), Vec3::new(0.0, 0.0, 2.0));
        let p = Vec3::new(1.0, 2.0, 0.5);
        assert_eq!(w.signed_distance(&p), 0.5);
        assert_eq!(w.normal_at(&p), Vec3::z());
        assert_eq!(w.closest_point(&p), Vec3::new(1.0, 2.0, 0.0));
    }

    #[test]
    fn cylinder_gradient_and_hessian_match_finite_differences() {
        let w = Wall::cylinder_inside("die", 5.0);
        let p = Vec3::new(1.3, -2.1, 0.7);
        let eps = 1e-6;
        for k in 0..3 {
            let mut e = Vec3::zeros();
            e[k] = eps;
            let fd = (w.signed_distance(&(p + e)) - w.signed_distance(&(p - e))) / (2.0 * eps);
            assert!((fd - w.normal_at(&p)[k]).abs() < 1e-8);
            let fdn = (w.normal_at(&(p + e)) - w.normal_at(&(p - e))) / (2.0 * eps);
            let h = w.distance_hessian(&p);
            for r in 0..3 {
                assert!((fdn[r] - h[(r, k)]).abs() < 1e-7, "hessian ({r},{k})");
            }
        }
    }
}
