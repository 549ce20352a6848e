//! Contact-law registry of grainpress: the law trait, typetag configuration, inventory entries.

#![warn(missing_docs)]
