//! Trajectory and flow-field metrics of CoFL (FGE, CR, Curv, PLR, AE, ME) exactly as the paper's Appendix B defines them, arc-length resampling, and aggregation into results tables.
