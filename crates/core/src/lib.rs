//! Shared vocabulary of grainpress: the scalar type, 3-vectors, elastic materials.
//!
//! grainpress is 3D and double precision only: every crate uses [`Real`] and [`Vec3`]
//! from here rather than being generic over dimension or precision.

#![warn(missing_docs)]

use serde::{Deserialize, Serialize};

pub mod parallel;

/// The one floating-point type of grainpress.
pub type Real = f64;
/// A 3-vector of [`Real`].
pub type Vec3 = nalgebra::Vector3<Real>;
/// A 3x3 matrix of [`Real`].
pub type Mat3 = nalgebra::Matrix3<Real>;

/// A linear-elastic, isotropic material.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Young's modulus E, in pascal.
    pub young_modulus: Real,
    /// Poisson's ratio nu, dimensionless, in (-1, 0.5].
    pub poisson_ratio: Real,
}

/// A material parameter outside its physical range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is invalid: {expected}")]
pub struct InvalidParameter {
    /// Name of the offending field, as written in a configuration.
    pub field: String,
    /// The rejected value.
    pub value: Real,
    /// What would have been accepted.
    pub expected: String,
}

impl InvalidParameter {
    /// Builds the error for `field = value`, explaining what is `expected`.
    pub fn new(field: impl Into<String>, value: Real, expected: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            value,
            expected: expected.into(),
        }
    }
}

/// Checks that `value` is finite and strictly positive.
pub fn require_positive(field: &str, value: Real) -> Result<Real, InvalidParameter> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(InvalidParameter::new(
            field,
            value,
            "expected a finite number > 0",
        ))
    }
}

impl Material {
    /// Checks E > 0 and -1 < nu <= 0.5.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        require_positive("young_modulus", self.young_modulus)?;
        let nu = self.poisson_ratio;
        if !(nu.is_finite() && nu > -1.0 && nu <= 0.5) {
            return Err(InvalidParameter::new(
                "poisson_ratio",
                nu,
                "expected -1 < poisson_ratio <= 0.5",
            ));
        }
        Ok(())
    }

    /// Plane-strain modulus E / (1 - nu^2).
    pub fn plane_strain_modulus(&self) -> Real {
        self.young_modulus / (1.0 - self.poisson_ratio * self.poisson_ratio)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn material_rejects_out_of_range_poisson_ratio() {
        let m = Material {
            young_modulus: 7e9,
            poisson_ratio: 0.6,
        };
        let err = m.validate().unwrap_err();
        assert_eq!(err.field, "poisson_ratio");
        assert!(
            Material {
                young_modulus: 7e9,
                poisson_ratio: 0.35
            }
            .validate()
            .is_ok()
        );
        assert!(
            Material {
                young_modulus: -1.0,
                poisson_ratio: 0.35
            }
            .validate()
            .is_err()
        );
    }
}
