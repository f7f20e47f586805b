//! Integration tests of cofl-geom against independent oracles: brute force, petgraph, and golden
//! outputs of scipy / scikit-image (`tools/make_geom_fixtures.py`).

#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

mod golden;
mod oracles;
