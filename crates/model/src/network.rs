//! The load-bearing network of a bed: which particles are rattlers.

use crate::contacts::Other;

/// Loaded contacts a particle needs to be held in place in 3D without friction.
pub const MIN_CONTACTS: usize = 4;

/// Marks the rattlers among `n` particles given their loaded contacts `(i, other)`: a rattler
/// has fewer than [`MIN_CONTACTS`] loaded contacts (walls included), removed iteratively,
/// since removing a rattler unloads its contacts for its neighbours (physics.md 6).
pub fn rattlers(n: usize, loaded: impl IntoIterator<Item = (u32, Other)>) -> Vec<bool> {
    let mut degree = vec![0usize; n];
    let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
    for (i, other) in loaded {
        degree[i as usize] += 1;
        if let Other::Particle(j) = other {
            degree[j as usize] += 1;
            adj[i as usize].push(j);
            adj[j as usize].push(i);
        }
    }
    let mut rattler = vec![false; n];
    let mut stack: Vec<usize> = (0..n).filter(|&i| degree[i] < MIN_CONTACTS).collect();
    while let Some(i) = stack.pop() {
        if rattler[i] {
            continue;
        }
        rattler[i] = true;
        for &j in &adj[i] {
            let j = j as usize;
            if !rattler[j] {
                degree[j] -= 1;
                if degree[j] < MIN_CONTACTS {
                    stack.push(j);
                }
            }
        }
    }
    rattler
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tetrahedron_on_walls_holds_and_a_loose_sphere_rattles() {
        // Particles 0..4 touch each other (3 contacts each) and one wall each: 4 contacts.
        let mut loaded = Vec::new();
        for i in 0..4u32 {
            for j in i + 1..4 {
                loaded.push((i, Other::Particle(j)));
            }
            loaded.push((i, Other::Wall(0)));
        }
        // Particle 4 touches 0, 1 and 2 only: a rattler, and removing it changes nothing.
        for i in 0..3 {
            loaded.push((i, Other::Particle(4)));
        }
        assert_eq!(
            rattlers(5, loaded.clone()),
            [false, false, false, false, true]
        );
        // Without the walls particles 3 and 4 have 3 contacts, and removing them leaves 0, 1
        // and 2 with 2 each: all rattle.
        loaded.retain(|(_, o)| matches!(o, Other::Particle(_)));
        assert_eq!(rattlers(5, loaded), [true; 5]);
    }
}
