//! A scene: spheres (centres, radii, materials) and rigid walls.

use grainpress_core::{Material, Real, Vec3};
use grainpress_geom::Wall;

/// The bodies of a granular scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Sphere centres, in metres.
    pub centers: Vec<Vec3>,
    /// Sphere radii, in metres.
    pub radii: Vec<Real>,
    /// Material of each sphere.
    pub materials: Vec<Material>,
    /// Rigid walls; their index is the wall id used in contacts.
    pub walls: Vec<Wall>,
}

impl Scene {
    /// Number of spheres.
    pub fn len(&self) -> usize {
        self.centers.len()
    }

    /// True when there is no sphere.
    pub fn is_empty(&self) -> bool {
        self.centers.is_empty()
    }

    /// Mean radius.
    pub fn mean_radius(&self) -> Real {
        self.radii.iter().sum::<Real>() / self.radii.len().max(1) as Real
    }

    /// A force scale of the scene: E* R^2 with the mean radius and the mean plane-strain
    /// modulus.
    pub fn force_scale(&self) -> Real {
        let r = self.mean_radius();
        let e = self
            .materials
            .iter()
            .map(|m| m.plane_strain_modulus())
            .sum::<Real>()
            / self.materials.len().max(1) as Real;
        e * r * r
    }

    /// Index of the wall called `name`.
    pub fn wall_index(&self, name: &str) -> Option<usize> {
        self.walls.iter().position(|w| w.name == name)
    }
}
