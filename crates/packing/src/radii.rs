//! Drawing sphere radii from a [`RadiusDistribution`].
//!
//! Radii come from their own ChaCha8 stream (stream 0 of the seed), drop positions from
//! another (stream 1), so changing the size distribution does not reshuffle where spheres are
//! dropped, and the whole bed is bitwise reproducible from the seed on every platform.

use grainpress_core::Real;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal};

use crate::PackingError;
use crate::config::{RadiusDistribution, max_radius_for};

/// Redraws allowed per truncated-lognormal sample before giving up (the configuration check
/// demands an acceptance rate of at least 1e-3).
const MAX_REDRAWS: usize = 100_000;

/// Draws `count` radii.
pub fn sample_radii(
    dist: &RadiusDistribution,
    count: usize,
    die_radius: Real,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Real>, PackingError> {
    let limit = max_radius_for(die_radius);
    let mut out = Vec::with_capacity(count);
    match *dist {
        RadiusDistribution::Monodisperse(v) => out.resize(count, v),
        RadiusDistribution::Uniform { min, max } => {
            for _ in 0..count {
                out.push(if max > min {
                    rng.random_range(min..=max)
                } else {
                    min
                });
            }
        }
        RadiusDistribution::Lognormal {
            median,
            sigma,
            min,
            max,
        } => {
            let ln = LogNormal::new(median.ln(), sigma).map_err(|e| PackingError::Sampling {
                index: 0,
                message: format!("lognormal(median = {median:e}, sigma = {sigma}): {e}"),
            })?;
            for index in 0..count {
                let mut drawn = None;
                for _ in 0..MAX_REDRAWS {
                    let r: Real = ln.sample(rng);
                    if (min..=max).contains(&r) {
                        drawn = Some(r);
                        break;
                    }
                }
                let r = drawn.ok_or_else(|| PackingError::Sampling {
                    index,
                    message: format!("no radius in [{min:e}, {max:e}] after {MAX_REDRAWS} draws"),
                })?;
                if r >= limit {
                    return Err(PackingError::Sampling {
                        index,
                        message: format!(
                            "drew radius {r:e}, not smaller than half the die radius; \
                             set packing.radius.max to truncate the lognormal"
                        ),
                    });
                }
                out.push(r);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn lognormal_samples_respect_truncation_and_median() {
        let d = RadiusDistribution::Lognormal {
            median: 1.0,
            sigma: 0.3,
            min: 1.0 / 1.8,
            max: 1.8,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut r = sample_radii(&d, 4001, 100.0, &mut rng).unwrap();
        assert!(r.iter().all(|&x| (1.0 / 1.8..=1.8).contains(&x)));
        r.sort_by(Real::total_cmp);
        assert!((r[2000] - 1.0).abs() < 0.03, "median {}", r[2000]);
    }

    #[test]
    fn uniform_samples_cover_the_interval() {
        let d = RadiusDistribution::Uniform { min: 1.0, max: 2.0 };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let r = sample_radii(&d, 2000, 100.0, &mut rng).unwrap();
        let mean = r.iter().sum::<Real>() / 2000.0;
        assert!((mean - 1.5).abs() < 0.03);
        assert!(r.iter().all(|&x| (1.0..=2.0).contains(&x)));
    }
}
