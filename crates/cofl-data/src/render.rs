//! Rendering of scenes into BEV views (top-down and oblique) with semantic maps and calibration.
