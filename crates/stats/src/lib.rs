//! Statistics of a granular state (physics.md 6): wall forces, coordination numbers with
//! and without rattlers, and normalised distributions of contact forces and radii per
//! contact kind, with moments.
//!
//! Everything here is a pure function of the converged contact states; nothing is solved.

#![warn(missing_docs)]

use grainpress_core::Real;
use grainpress_model::network::rattlers;
use grainpress_model::{ContactState, Other};
use serde::{Deserialize, Serialize};

/// Coordination statistics.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Coordination {
    /// Mechanical coordination number Z = 2 N+ / N over all particles.
    pub z_mech: Real,
    /// Z over non-rattlers: 2 N+' / N' with N+' the loaded contacts between non-rattlers.
    pub z_nonrattler: Real,
    /// Fraction of particles that are rattlers.
    pub rattler_fraction: Real,
    /// Number of loaded particle-particle contacts N+.
    pub n_contacts_pp: usize,
    /// Number of loaded particle-wall contacts, all walls.
    pub n_contacts_wall: usize,
}

/// Mechanical coordination (physics.md 6). A contact is loaded when its force exceeds
/// `force_threshold`; a rattler has fewer than 4 loaded contacts (walls included), removed
/// iteratively: removing a rattler unloads its contacts for its neighbours.
pub fn coordination(
    n_particles: usize,
    contacts: &[ContactState],
    force_threshold: Real,
) -> Coordination {
    let loaded: Vec<&ContactState> = contacts
        .iter()
        .filter(|c| c.force > force_threshold)
        .collect();
    let (n_pp, n_wall) = loaded.iter().fold((0, 0), |(pp, w), c| match c.other {
        Other::Particle(_) => (pp + 1, w),
        Other::Wall(_) => (pp, w + 1),
    });
    let rattler = rattlers(n_particles, loaded.iter().map(|c| (c.i, c.other)));
    let n_rattlers = rattler.iter().filter(|&&r| r).count();
    let kept_pp = loaded
        .iter()
        .filter(|c| match c.other {
            Other::Particle(j) => !rattler[c.i as usize] && !rattler[j as usize],
            Other::Wall(_) => false,
        })
        .count();
    let n_kept = n_particles - n_rattlers;
    Coordination {
        z_mech: if n_particles > 0 {
            2.0 * n_pp as Real / n_particles as Real
        } else {
            0.0
        },
        z_nonrattler: if n_kept > 0 {
            2.0 * kept_pp as Real / n_kept as Real
        } else {
            0.0
        },
        rattler_fraction: if n_particles > 0 {
            n_rattlers as Real / n_particles as Real
        } else {
            0.0
        },
        n_contacts_pp: n_pp,
        n_contacts_wall: n_wall,
    }
}

/// Total force and contact count on one wall.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct WallLoad {
    /// Wall name.
    pub name: String,
    /// Sum of the normal forces of its contacts, newtons.
    pub force: Real,
    /// Number of loaded contacts.
    pub contacts: usize,
}

/// Loads per wall, in the order of `wall_names`.
pub fn wall_loads(
    wall_names: &[&str],
    contacts: &[ContactState],
    force_threshold: Real,
) -> Vec<WallLoad> {
    let mut out: Vec<WallLoad> = wall_names
        .iter()
        .map(|n| WallLoad {
            name: n.to_string(),
            ..Default::default()
        })
        .collect();
    for c in contacts {
        if let Other::Wall(w) = c.other {
            let l = &mut out[w as usize];
            l.force += c.force;
            if c.force > force_threshold {
                l.contacts += 1;
            }
        }
    }
    out
}

/// A distribution of a quantity normalised by its mean, as a histogram with moments.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Distribution {
    /// What is distributed (`force_pp`, `force_wall_punch`, `radius_pp`, ...).
    pub name: String,
    /// Number of samples.
    pub count: usize,
    /// Mean of the raw quantity (SI units; radii as a/R, dimensionless).
    pub mean: Real,
    /// Standard deviation of x/mean.
    pub std: Real,
    /// Skewness of x/mean.
    pub skewness: Real,
    /// Excess kurtosis of x/mean.
    pub kurtosis: Real,
    /// Bin width in units of the mean.
    pub bin_width: Real,
    /// Probability density of x/mean per bin, bins starting at 0.
    pub density: Vec<Real>,
}

/// Normalised distribution of `samples` with bins of `bin_width` (in units of the mean).
pub fn distribution(name: &str, samples: &[Real], bin_width: Real) -> Distribution {
    let n = samples.len();
    let mut d = Distribution {
        name: name.to_string(),
        count: n,
        bin_width,
        ..Default::default()
    };
    if n == 0 {
        return d;
    }
    let mean = samples.iter().sum::<Real>() / n as Real;
    d.mean = mean;
    if mean <= 0.0 {
        return d;
    }
    let f: Vec<Real> = samples.iter().map(|x| x / mean).collect();
    let m2 = f.iter().map(|x| (x - 1.0).powi(2)).sum::<Real>() / n as Real;
    let m3 = f.iter().map(|x| (x - 1.0).powi(3)).sum::<Real>() / n as Real;
    let m4 = f.iter().map(|x| (x - 1.0).powi(4)).sum::<Real>() / n as Real;
    d.std = m2.sqrt();
    if m2 > 0.0 {
        d.skewness = m3 / m2.powf(1.5);
        d.kurtosis = m4 / (m2 * m2) - 3.0;
    }
    let fmax = f.iter().fold(0.0, |m: Real, x| m.max(*x));
    let nbins = ((fmax / bin_width).floor() as usize + 1).min(10_000);
    let mut counts = vec![0usize; nbins];
    for x in &f {
        counts[((x / bin_width) as usize).min(nbins - 1)] += 1;
    }
    d.density = counts
        .iter()
        .map(|&c| c as Real / (n as Real * bin_width))
        .collect();
    d
}

/// The distributions of physics.md 6: particle-particle forces, particle-wall forces per
/// wall, and contact radius a/R for both kinds (R = radius of the contact's particle `i`).
pub fn contact_distributions(
    wall_names: &[&str],
    radii: &[Real],
    contacts: &[ContactState],
    force_threshold: Real,
    bin_width: Real,
) -> Vec<Distribution> {
    let loaded = || contacts.iter().filter(|c| c.force > force_threshold);
    let pp = || loaded().filter(|c| matches!(c.other, Other::Particle(_)));
    let pw = || loaded().filter(|c| matches!(c.other, Other::Wall(_)));
    let mut out = vec![distribution(
        "force_pp",
        &pp().map(|c| c.force).collect::<Vec<_>>(),
        bin_width,
    )];
    for (w, name) in wall_names.iter().enumerate() {
        let f: Vec<Real> = pw()
            .filter(|c| c.other == Other::Wall(w as u32))
            .map(|c| c.force)
            .collect();
        out.push(distribution(&format!("force_wall_{name}"), &f, bin_width));
    }
    out.push(distribution(
        "force_wall",
        &pw().map(|c| c.force).collect::<Vec<_>>(),
        bin_width,
    ));
    let a = |c: &ContactState| c.radius / radii[c.i as usize];
    out.push(distribution(
        "radius_pp",
        &pp().map(a).collect::<Vec<_>>(),
        bin_width,
    ));
    out.push(distribution(
        "radius_wall",
        &pw().map(a).collect::<Vec<_>>(),
        bin_width,
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use grainpress_core::Vec3;

    fn pp(i: u32, j: u32, f: Real) -> ContactState {
        ContactState {
            i,
            other: Other::Particle(j),
            overlap: 0.0,
            gamma: 0.0,
            force: f,
            radius: 0.0,
            normal: Vec3::z(),
        }
    }

    #[test]
    fn rattlers_are_removed_iteratively() {
        // A complete graph K5 (degree 4 each) plus particle 5 hanging on 0 with 3 contacts
        // to 0, 1, 2 (a rattler) and particle 6 touching nothing.
        let mut c = vec![];
        for i in 0..5 {
            for j in i + 1..5 {
                c.push(pp(i, j, 1.0));
            }
        }
        c.extend([pp(0, 5, 1.0), pp(1, 5, 1.0), pp(2, 5, 1.0), pp(3, 6, 0.0)]);
        let z = coordination(7, &c, 0.0);
        assert_eq!(z.n_contacts_pp, 13);
        assert!((z.z_mech - 26.0 / 7.0).abs() < 1e-12);
        assert!((z.z_nonrattler - 4.0).abs() < 1e-12);
        assert!((z.rattler_fraction - 2.0 / 7.0).abs() < 1e-12);
        // Unloading one K5 edge makes 0 and 1 fall below 4 once 5 is removed: all collapse.
        c[0].force = 0.0;
        let z = coordination(7, &c, 0.0);
        assert_eq!(z.rattler_fraction, 1.0);
        assert_eq!(z.z_nonrattler, 0.0);
    }

    #[test]
    fn distribution_is_normalised_with_exact_moments() {
        let d = distribution("x", &[1.0, 2.0, 3.0], 0.25);
        assert!((d.mean - 2.0).abs() < 1e-15);
        assert!((d.std - (2.0 / 3.0f64).sqrt() / 2.0).abs() < 1e-15);
        assert!(d.skewness.abs() < 1e-12);
        let integral: Real = d.density.iter().sum::<Real>() * d.bin_width;
        assert!((integral - 1.0).abs() < 1e-12);
    }
}
