//! Gonzalez-Cuitino nonlocal contact law for grainpress.

#![warn(missing_docs)]
