//! Integration tests of cofl-geom against independent oracles: brute force, petgraph, and golden
//! outputs of scipy / scikit-image (`tools/make_geom_fixtures.py`).

mod golden;
mod oracles;
