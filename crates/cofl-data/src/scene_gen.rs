//! Procedural generation of indoor scenes.
