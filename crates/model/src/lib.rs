//! The mechanical system of a granular scene.
//!
//! Composes a [`Scene`] (spheres and walls), a contact law and the candidate contacts found
//! by neighbour search into the equilibrium equations (physics.md 2), and hands them to the
//! solver as residuals and sparse Jacobians. Pairwise laws give a symmetric system in the
//! sphere centres (the gradient and Hessian of the contact energy); laws that couple all
//! contacts of a particle widen it with one unknown per contact.

#![warn(missing_docs)]

pub mod contacts;
pub mod network;
pub mod nonlocal;
pub mod pairwise;
pub mod relax;
pub mod scene;
pub mod system;

pub use contacts::{Contact, ContactList, Other};
pub use relax::RelaxConfig;
pub use scene::Scene;
pub use system::{
    Balance, ContactState, SolveReport, State, System, SystemConfig, SystemCounters, Tangent,
    Tolerance,
};
