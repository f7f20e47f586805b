//! Grid kernels for cofl: masks, exact Euclidean distance transforms, cost-weighted multi-source
//! Dijkstra, Gaussian and Sobel filters, bilinear sampling, connected components, shape
//! rasterisation and A*.
//!
//! Every raster is an [`ndarray::Array2`] indexed `[row, col]` (row = `py`, col = `px`); the
//! conventions that tie rasters to pixel and normalized coordinates live in [`math`] and are not
//! restated elsewhere.
//!
//! Kernels that take input from outside return [`Result`]; the error type is [`GeomError`].
//!
//! ```
//! use cofl_geom::{distance_transform::distance_to_obstacles, rasterize::fill_disc, math::PixelPoint};
//! use ndarray::Array2;
//!
//! let mut free = Array2::from_elem((32, 48), true);
//! fill_disc(&mut free.view_mut(), PixelPoint::new(24.0, 16.0), 4.0, false).unwrap();
//! let clearance = distance_to_obstacles(&free.view()).unwrap();
//! assert_eq!(clearance[[16, 24]], 0.0);
//! assert!(clearance[[0, 0]] > 20.0);
//! ```

pub mod astar;
pub mod bilinear;
pub mod connected_components;
pub mod dijkstra_grid;
pub mod distance_transform;
mod error;
pub mod filters;
pub mod math;
pub mod polyline;
mod radix_heap;
pub mod rasterize;
pub mod reachability;

pub use error::{GeomError, Result};
