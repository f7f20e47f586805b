//! The size limits: every number a user gives (a flag, a config key, a checkpoint's
//! `config.json`) that sizes an allocation is checked against one of these where it is parsed,
//! before anything is allocated, with an error that names the flag or the key. The limits of the
//! lower crates (annotation, rollout, maps) are re-exported here so that [`TABLE`] lists them all.

use anyhow::{Result, bail};

pub use cofl_annotate::{MAX_BAND_PX, MAX_PIXELS, MAX_POINTS, MAX_SIGMA};
pub use cofl_rollout::{MAX_STEPS, MAX_TRAJECTORY_POINTS};

/// Largest query grid side g̃ (`--grid`, `--grids`, the planner's grid): g̃² nodes.
pub const MAX_GRID: usize = 1024;
/// Largest `k` of the metrics' resampling (`cofl metrics --k`).
pub const MAX_METRICS_K: usize = 100_000;
/// Largest canvas scale of `cofl render --scale`.
pub const MAX_RENDER_SCALE: usize = 32;
/// Largest canvas of `cofl render`, in pixels (scale × map side, squared).
pub const MAX_RENDER_PIXELS: usize = 8192 * 8192;
/// Largest training batch (`--batch-size`, `batch_size`).
pub const MAX_BATCH: usize = 4096;
/// Largest number of queries per training or validation example (`queries`, `val_queries`).
pub const MAX_QUERIES: usize = 65_536;
/// Largest model input side (`image_size` of a train config or a checkpoint).
pub const MAX_IMAGE_SIZE: usize = 1024;
/// Largest number of epochs (`--epochs`, `epochs`).
pub const MAX_EPOCHS: usize = 100_000;
/// Largest warm-up (`warmup_steps`).
pub const MAX_WARMUP_STEPS: usize = 10_000_000;

/// Longest VLM model name (`--vlm-model`), in characters.
pub const MAX_VLM_MODEL_CHARS: usize = 256;
/// Longest VLM base URL (`--vlm-base-url`), in characters.
pub const MAX_VLM_URL_CHARS: usize = 2048;
/// Longest VLM request timeout (`--vlm-timeout`), in seconds.
pub const MAX_VLM_TIMEOUT_S: usize = 3600;
/// Largest VLM reply body read (HTTP or `--vlm-replay`), in bytes.
pub const MAX_VLM_REPLY_BYTES: usize = 4 << 20;
/// Largest logged VLM request read back by `--vlm-replay` (it holds the image), in bytes.
pub const MAX_VLM_REQUEST_BYTES: usize = 256 << 20;
/// Most waypoints a Pure VLM reply may hold, and most it may be asked for (`vlm.waypoints`).
pub const MAX_VLM_WAYPOINTS: usize = 10_000;
/// Most obstacle boxes a VLM+Planner reply may hold.
pub const MAX_VLM_BOXES: usize = 1000;

/// Most trials per case of `cofl sim` (`--trials`).
pub const MAX_SIM_TRIALS: usize = 100;
/// Largest view side of `cofl sim` (`--size`), pixels.
pub const MAX_VIEW_SIZE: usize = 1024;
/// Largest scene JSON read by `cofl sim --scene`, bytes.
pub const MAX_SCENE_BYTES: usize = 64 << 20;
/// Highest replanning rate of `cofl sim` (`--replan-hz`), Hz (the control rate).
pub const MAX_REPLAN_HZ: f64 = 30.0;
/// Largest DP horizon T and number of diffusion levels (a DP checkpoint's `dp.horizon`,
/// `dp.diffusion_steps`).
pub use cofl_model::dp::MAX_HORIZON as MAX_DP_HORIZON;
/// Largest number of DP sampler steps (`--dp-steps`).
pub const MAX_DP_STEPS: usize = 1000;
/// Largest number of DP sampling seeds per episode (`--dp-seeds`).
pub const MAX_DP_SEEDS: usize = 100;
/// Largest number of pseudo receding-horizon segments (`--rh-segments`).
pub const MAX_RH_SEGMENTS: usize = 100;

/// Most variants `cofl study` trains at once (`--jobs`).
pub const MAX_STUDY_JOBS: usize = 16;

/// Largest cell grid side of a training query sampler (`sampler.grid`, `val_sampler.grid`).
pub const MAX_SAMPLER_GRID: usize = 256;
/// Most repetitions of a timed command (`cofl navigate --repeat`, `cofl bench --repeat`).
pub const MAX_REPEAT: usize = 10_000;
/// Most grid sides one `cofl bench` sweeps (`--grids`).
pub const MAX_BENCH_GRIDS: usize = 64;
/// Most scenes `cofl demo` synthesises (`--scenes`).
pub const MAX_DEMO_SCENES: usize = 1000;
/// Most rows of a `cofl data preview` contact sheet (`--count`).
pub const MAX_PREVIEW_COUNT: usize = 1000;
/// Most episodes `cofl demo` evaluates (`--episodes`).
pub const MAX_DEMO_EPISODES: usize = 100_000;
pub use cofl_data::dataset::{MAX_ROOMS, MAX_SCENES};
pub use cofl_data::render::{MAX_HEIGHTFIELD_CELLS, MAX_SCENE_SIDE_M};

/// One line of the limits table: what is limited, its largest value, where it is checked.
#[derive(Debug, Clone, Copy)]
pub struct Limit {
    /// The flags and keys it applies to.
    pub what: &'static str,
    /// The largest accepted value.
    pub max: f64,
}

/// Every size limit, for the documentation (`ARCHITECTURE.md` prints this table) and the tests.
pub const TABLE: &[Limit] = &[
    Limit {
        what: "map or image pixels (--semantic, --image, views)",
        max: MAX_PIXELS as f64,
    },
    Limit {
        what: "annotation band / rho_safe in pixels (--band, --rho-safe)",
        max: MAX_BAND_PX,
    },
    Limit {
        what: "annotation smoothing sigma in pixels (--sigma)",
        max: MAX_SIGMA,
    },
    Limit {
        what: "trajectory points (--points, annotate.points)",
        max: MAX_POINTS as f64,
    },
    Limit {
        what: "Euler steps T (--steps)",
        max: MAX_STEPS as f64,
    },
    Limit {
        what: "trajectory points of one rollout, starts x (T + 1)",
        max: MAX_TRAJECTORY_POINTS as f64,
    },
    Limit {
        what: "query grid side (--grid, --grids)",
        max: MAX_GRID as f64,
    },
    Limit {
        what: "metrics resampling (--k)",
        max: MAX_METRICS_K as f64,
    },
    Limit {
        what: "render scale (--scale)",
        max: MAX_RENDER_SCALE as f64,
    },
    Limit {
        what: "render canvas pixels",
        max: MAX_RENDER_PIXELS as f64,
    },
    Limit {
        what: "batch size (--batch-size, batch_size)",
        max: MAX_BATCH as f64,
    },
    Limit {
        what: "queries per example (queries, val_queries)",
        max: MAX_QUERIES as f64,
    },
    Limit {
        what: "model input side (image_size)",
        max: MAX_IMAGE_SIZE as f64,
    },
    Limit {
        what: "epochs (--epochs, epochs)",
        max: MAX_EPOCHS as f64,
    },
    Limit {
        what: "warm-up steps (warmup_steps)",
        max: MAX_WARMUP_STEPS as f64,
    },
    Limit {
        what: "VLM model name characters (--vlm-model)",
        max: MAX_VLM_MODEL_CHARS as f64,
    },
    Limit {
        what: "VLM base URL characters (--vlm-base-url)",
        max: MAX_VLM_URL_CHARS as f64,
    },
    Limit {
        what: "VLM request timeout in seconds (--vlm-timeout)",
        max: MAX_VLM_TIMEOUT_S as f64,
    },
    Limit {
        what: "VLM reply bytes (HTTP body, --vlm-replay reply files)",
        max: MAX_VLM_REPLY_BYTES as f64,
    },
    Limit {
        what: "VLM logged request bytes (--vlm-replay request files)",
        max: MAX_VLM_REQUEST_BYTES as f64,
    },
    Limit {
        what: "Pure VLM waypoints (a reply's trajectory, vlm.waypoints)",
        max: MAX_VLM_WAYPOINTS as f64,
    },
    Limit {
        what: "VLM+Planner obstacle boxes in a reply",
        max: MAX_VLM_BOXES as f64,
    },
    Limit {
        what: "simulated trials per case (cofl sim --trials)",
        max: MAX_SIM_TRIALS as f64,
    },
    Limit {
        what: "simulated view side in pixels (cofl sim --size)",
        max: MAX_VIEW_SIZE as f64,
    },
    Limit {
        what: "scene JSON bytes (cofl sim --scene)",
        max: MAX_SCENE_BYTES as f64,
    },
    Limit {
        what: "replanning rate in Hz (cofl sim --replan-hz)",
        max: MAX_REPLAN_HZ,
    },
    Limit {
        what: "DP horizon T and diffusion levels (a DP config's dp.horizon, dp.diffusion_steps)",
        max: MAX_DP_HORIZON as f64,
    },
    Limit {
        what: "DP sampler steps (cofl eval --dp-steps)",
        max: MAX_DP_STEPS as f64,
    },
    Limit {
        what: "DP sampling seeds per episode (cofl eval --dp-seeds)",
        max: MAX_DP_SEEDS as f64,
    },
    Limit {
        what: "pseudo receding-horizon segments (cofl eval --rh-segments)",
        max: MAX_RH_SEGMENTS as f64,
    },
    Limit {
        what: "variants trained at once (cofl study --jobs)",
        max: MAX_STUDY_JOBS as f64,
    },
    Limit {
        what: "training query sampler grid side (sampler.grid, val_sampler.grid)",
        max: MAX_SAMPLER_GRID as f64,
    },
    Limit {
        what: "repetitions of a timed command (navigate --repeat, bench --repeat)",
        max: MAX_REPEAT as f64,
    },
    Limit {
        what: "grid sides of one bench sweep (number of --grids values)",
        max: MAX_BENCH_GRIDS as f64,
    },
    Limit {
        what: "scenes of a synthesis (data synth --scenes, scenes)",
        max: MAX_SCENES as f64,
    },
    Limit {
        what: "rooms per synthesised scene (scene.min_rooms, scene.max_rooms)",
        max: MAX_ROOMS as f64,
    },
    Limit {
        what: "scene side in metres (scene.max_size_m, a --scene file's width_m/height_m)",
        max: MAX_SCENE_SIDE_M,
    },
    Limit {
        what: "scene height-field cells (side x heightfield.px_per_m, squared)",
        max: MAX_HEIGHTFIELD_CELLS,
    },
    Limit {
        what: "scenes of cofl demo (--scenes)",
        max: MAX_DEMO_SCENES as f64,
    },
    Limit {
        what: "rows of a data preview sheet (--count)",
        max: MAX_PREVIEW_COUNT as f64,
    },
    Limit {
        what: "episodes of cofl demo (--episodes)",
        max: MAX_DEMO_EPISODES as f64,
    },
];

/// `value` in `[min, max]`, else one error line naming `what` (a flag such as `--grid` or a key
/// such as `config.toml: batch_size`).
pub fn check_range(what: &str, value: usize, min: usize, max: usize) -> Result<()> {
    if value < min || value > max {
        bail!("{what} = {value}: expected a whole number in [{min}, {max}]");
    }
    Ok(())
}

/// A finite `value` in `[min, max]`, else one error line naming `what`.
pub fn check_real(what: &str, value: f64, min: f64, max: f64) -> Result<()> {
    if !(value.is_finite() && value >= min && value <= max) {
        bail!("{what} = {value}: expected a finite number in [{min}, {max}]");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_name_what_they_check() {
        assert!(check_range("--grid", 100, 2, MAX_GRID).is_ok());
        let e = check_range("--grid", 1_000_000, 2, MAX_GRID)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "--grid = 1000000: expected a whole number in [2, 1024]");
        assert!(check_range("--grid", 1, 2, MAX_GRID).is_err());
        assert!(check_real("lr", f64::NAN, 0.0, 1.0).is_err());
        assert!(check_real("lr", 0.5, 0.0, 1.0).is_ok());
        assert!(check_real("lr", f64::INFINITY, 0.0, f64::MAX).is_err());
        assert!(TABLE.iter().all(|l| l.max > 0.0 && !l.what.is_empty()));
    }
}
