//! Continuous flow fields for language-conditioned navigation: the facade over the cofl crates and
//! the pipelines that join them.
//!
//! Each layer of the workspace is re-exported under a short name; see `ARCHITECTURE.md` for the
//! crate table.

pub use cofl_geom as geom;
