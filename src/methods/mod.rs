//! Navigation methods evaluated side by side by `cofl eval`, pluggable by name: each turns an
//! [`Episode`] (BEV image, instruction, start; plus what an oracle may read) into a trajectory in
//! normalized coordinates and, when it has one, a flow field on the evaluation grid.
//!
//! Every method is one file of this folder and one line of [`REGISTRY`]: its name, its help
//! text, the options it takes (`cofl eval --method-opt NAME.KEY=VALUE`, parsed into the method's
//! own settings type, unknown keys rejected) and its constructor. `cofl eval --methods` and its
//! `--help` read the registry, so a new method appears there by being listed.
//!
//! | name | method |
//! |---|---|
//! | `cofl` | the trained CoFL model: context once, lazy `g̃ × g̃` query grid, Euler rollout |
//! | `gt` | the ground-truth field `V*` rolled out with the same rule (upper bound) |
//! | `naive` | a straight line from the start to the true goal |
//! | `planner` | Appendix C.2's planner fed with ground-truth boxes ("oracle perception") |
//! | `cofl-true-speed`, `cofl-true-direction` | diagnostics: half of the model's field replaced by the annotation's |
//! | `vlm` | the paper's Pure VLM baseline: a VLM behind an OpenAI-compatible endpoint returns the waypoints |
//! | `vlm-planner` | the paper's VLM+Planner baseline: the VLM's target and obstacle boxes, `planner`'s A* |
//! | `dp-c-ddpm`, `dp-t-ddpm`, `dp-c-flow` | the paper's Diffusion-Policy baselines, each from its own checkpoint ([`dp`]) |

mod box_planner;
mod cofl;
pub mod dp;
mod ground_truth;
mod grounded;
mod oracle_mix;
mod oracle_planner;
mod straight_line;
mod vlm;
mod vlm_planner;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use ndarray::{Array2, Array3};
use serde::de::DeserializeOwned;

use cofl_annotate::{Annotation, LabelMap, annotate};
use cofl_data::dataset::SampleRecord;
use cofl_data::loader::Dataset;
use cofl_geom::bilinear::VectorSampler;
use cofl_rollout::{RolloutParams, grid_node_point};

use crate::checkpoint::Checkpoint;
use crate::vlm::{ReplyCounts, VlmOptions};

pub use self::cofl::CoflMethod;
pub use box_planner::{BoxPlanner, MAX_PLANNER_GRID, NormBox, PlannerSettings};
pub use cofl_rollout::{DEFAULT_HALO, lazy_rollout};
pub use ground_truth::GroundTruth;
pub use oracle_planner::OraclePlanner;
pub use straight_line::StraightLine;
pub use vlm::{PureVlm, PureVlmSettings};
pub use vlm_planner::{VlmPlanner, VlmPlannerSettings};

/// Everything about one evaluation episode. Methods read `image`, `instruction` and `start`;
/// oracles and the metrics also read the annotation.
pub struct Episode {
    /// Sample id.
    pub id: String,
    /// Table section (the view kind: `top_down` or `oblique`).
    pub section: String,
    /// The BEV view.
    pub image: RgbImage,
    /// The instruction.
    pub instruction: String,
    /// Start, normalized.
    pub start: [f64; 2],
    /// The annotated reference trajectory τ*, normalized.
    pub reference: Vec<[f64; 2]>,
    /// The view's semantic map.
    pub semantic: Array2<u16>,
    /// The annotation of the sample's target on the semantic map.
    pub annotation: Annotation,
    /// `true` = obstacle (the complement of the annotation's free mask).
    pub obstacles: Array2<bool>,
}

impl Episode {
    /// The episode of a dataset sample: reads the view and its semantic map and annotates the
    /// target.
    pub fn from_record(ds: &Dataset, rec: &SampleRecord) -> Result<Self> {
        let semantic = ds.semantic(rec)?;
        let annotation = annotate(
            &semantic.view(),
            ds.labels(),
            &rec.target,
            ds.annotate_params(),
        )?;
        let obstacles = annotation.free.mapv(|f| !f);
        Ok(Self {
            id: rec.id.clone(),
            section: rec.kind.clone(),
            image: ds.image(rec)?,
            instruction: rec.instruction.clone(),
            start: rec.start,
            reference: rec
                .trajectory
                .iter()
                .map(|p| [f64::from(p[0]), f64::from(p[1])])
                .collect(),
            semantic,
            annotation,
            obstacles,
        })
    }

    /// The true goal: the reference trajectory's last point.
    pub fn goal(&self) -> [f64; 2] {
        *self.reference.last().unwrap_or(&self.start)
    }

    /// The ground-truth field sampled at the nodes of the `g × g` grid, `[g, g, 2]`.
    pub fn reference_grid(&self, g: usize) -> Result<Array3<f32>> {
        let sampler = VectorSampler::new(self.annotation.flow.view())?;
        Ok(Array3::from_shape_fn((g, g, 2), |(i, j, c)| {
            sampler.sample_f64(grid_node_point(i, j, g))[c] as f32
        }))
    }
}

/// What a method produced for one episode.
pub struct MethodOutput {
    /// The trajectory, normalized.
    pub trajectory: Vec<[f64; 2]>,
    /// The method's field on the evaluation grid, `[g, g, 2]`, when it has one (for AE and ME).
    pub field: Option<Array3<f32>>,
    /// Wall-clock milliseconds from (image, instruction, start) to the trajectory.
    pub latency_ms: f64,
    /// Query-grid nodes the model evaluated for the trajectory (lazy grid), when it has one.
    pub evaluated_nodes: Option<usize>,
}

/// A navigation method.
pub trait Method {
    /// Command-line name (`cofl`, `gt`, …), also the key in `--json`.
    fn name(&self) -> &str;
    /// Row label in the table.
    fn display_name(&self) -> &str;
    /// Head parameters, when the method has a learned head.
    fn head_params(&self) -> Option<usize> {
        None
    }
    /// Whether the trajectory integrates a field over time (so it can come to rest or still be
    /// moving at the end), rather than being a path resampled by arc length. Default: `true`.
    fn is_rollout(&self) -> bool {
        true
    }
    /// Run on one episode.
    fn run(&mut self, episode: &Episode) -> Result<MethodOutput>;
    /// Sampling seeds a stochastic method's metrics are averaged over: `cofl eval` runs
    /// [`Self::run_seeded`] once per seed and scores each trajectory. Default: 1.
    fn sampling_seeds(&self) -> usize {
        1
    }
    /// Run on one episode with sampling seed `k` (`0..sampling_seeds()`). Default: [`Self::run`].
    fn run_seeded(&mut self, episode: &Episode, k: usize) -> Result<MethodOutput> {
        let _ = k;
        self.run(episode)
    }
    /// For a method that asks a remote model: its counts so far (failed episodes, episodes
    /// parsed after a retry, …), reported in `cofl eval`'s JSON. Default: `None`.
    fn reply_counts(&self) -> Option<ReplyCounts> {
        None
    }
    /// For a method that predicts the goal before the field (the grounded pipeline): the goal it
    /// predicted in its last [`Method::run`], which `cofl eval` scores against the annotation's
    /// goal cells ([`crate::eval_grounding`]). Default: `None`.
    fn predicted_goal(&self) -> Option<&crate::checkpoint::grounded::PredictedGoal> {
        None
    }
}

/// Settings shared by every method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MethodSettings {
    /// Query grid side `g̃` (also the AE/ME grid).
    pub grid: usize,
    /// Halo of the lazy grid (see `LazyGrid::with_halo`; trajectories do not depend on it).
    pub halo: usize,
    /// Rollout.
    pub rollout: RolloutParams,
}

impl Default for MethodSettings {
    fn default() -> Self {
        Self {
            grid: 100,
            halo: DEFAULT_HALO,
            rollout: RolloutParams::default(),
        }
    }
}

/// Options of one method (`--method-opt NAME.KEY=VALUE`), keyed by option name.
pub type MethodOptions = serde_json::Map<String, serde_json::Value>;

/// What a method's constructor may read.
#[derive(Clone, Copy)]
pub struct MethodContext<'a> {
    /// The checkpoint given to `cofl eval --checkpoint`, if any.
    pub checkpoint: Option<&'a Checkpoint>,
    /// The shared settings.
    pub settings: MethodSettings,
    /// The dataset's label map.
    pub labels: &'a LabelMap,
    /// This method's own options.
    pub options: &'a MethodOptions,
    /// The VLM endpoint flags (`--vlm-*`) for the `vlm` methods.
    pub vlm: &'a VlmOptions,
}

impl MethodContext<'_> {
    /// The method's options parsed into its settings type `T` (defaults for absent keys; an
    /// unknown key or a wrong type is an error naming the method).
    pub fn options<T: DeserializeOwned>(&self, method: &str) -> Result<T> {
        serde_json::from_value(serde_json::Value::Object(self.options.clone()))
            .with_context(|| format!("--method-opt {method}.*"))
    }
}

/// A method's constructor.
pub type BuildMethod = for<'a> fn(&MethodContext<'a>) -> Result<Box<dyn Method + 'a>>;

/// One line of the registry.
#[derive(Debug, Clone, Copy)]
pub struct MethodEntry {
    /// Command-line name, also the key in `--json`.
    pub name: &'static str,
    /// One line of help.
    pub help: &'static str,
    /// Its options, `KEY=DEFAULT (meaning)`, comma-separated (empty: none).
    pub options: &'static str,
    /// Whether it needs `--checkpoint`.
    pub needs_checkpoint: bool,
    /// Whether `cofl eval` runs it when `--methods` is not given (diagnostics are not).
    pub default: bool,
    /// The constructor.
    pub build: BuildMethod,
}

/// Every method, in the default table order.
pub const REGISTRY: &[MethodEntry] = &[
    cofl::ENTRY,
    ground_truth::ENTRY,
    straight_line::ENTRY,
    oracle_planner::ENTRY,
    oracle_mix::TRUE_SPEED,
    oracle_mix::TRUE_DIRECTION,
    grounded::ENTRY,
    vlm::ENTRY,
    vlm_planner::ENTRY,
    dp::C_DDPM,
    dp::T_DDPM,
    dp::C_FLOW,
];

/// The registered method names, in table order.
pub fn method_names() -> Vec<&'static str> {
    REGISTRY.iter().map(|e| e.name).collect()
}

/// The methods `cofl eval` runs by default (every registered one but the diagnostics), in table
/// order.
pub fn default_method_names() -> Vec<&'static str> {
    REGISTRY
        .iter()
        .filter(|e| e.default)
        .map(|e| e.name)
        .collect()
}

/// The registry entry called `name`.
pub fn method_entry(name: &str) -> Result<&'static MethodEntry> {
    REGISTRY.iter().find(|e| e.name == name).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown method {name:?} (known: {})",
            method_names().join(", ")
        )
    })
}

/// One line per method for `--help`: name, help and options.
pub fn methods_help() -> String {
    REGISTRY
        .iter()
        .map(|e| {
            let opts = if e.options.is_empty() {
                String::new()
            } else {
                format!(" [options: {}]", e.options)
            };
            format!("{}: {}{opts}", e.name, e.help)
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The method called `name` (with no options); `cofl` needs a checkpoint.
pub fn method_by_name<'a>(
    name: &str,
    checkpoint: Option<&'a Checkpoint>,
    settings: MethodSettings,
    labels: &'a LabelMap,
) -> Result<Box<dyn Method + 'a>> {
    static NO_OPTIONS: std::sync::LazyLock<MethodOptions> =
        std::sync::LazyLock::new(MethodOptions::new);
    static NO_VLM: std::sync::LazyLock<VlmOptions> = std::sync::LazyLock::new(VlmOptions::default);
    build_method(
        name,
        &MethodContext {
            checkpoint,
            settings,
            labels,
            options: &NO_OPTIONS,
            vlm: &NO_VLM,
        },
    )
}

/// The method called `name` built in `ctx`.
pub fn build_method<'a>(name: &str, ctx: &MethodContext<'a>) -> Result<Box<dyn Method + 'a>> {
    let entry = method_entry(name)?;
    if entry.needs_checkpoint && ctx.checkpoint.is_none() {
        bail!("method {name} needs --checkpoint");
    }
    if entry.options.is_empty()
        && let Some(key) = ctx.options.keys().next()
    {
        bail!("--method-opt {name}.{key}: method {name} takes no options");
    }
    (entry.build)(ctx)
}

/// Parse `--method-opt NAME.KEY=VALUE` flags into per-method options. `VALUE` is read as JSON
/// when it parses (`128`, `0.5`, `true`, `"text"`), else as a string; `NAME` must be a
/// registered method.
pub fn parse_method_opts(
    flags: &[String],
) -> Result<std::collections::BTreeMap<String, MethodOptions>> {
    let mut out = std::collections::BTreeMap::<String, MethodOptions>::new();
    for f in flags {
        let (lhs, value) = f
            .split_once('=')
            .with_context(|| format!("--method-opt {f:?}: expected NAME.KEY=VALUE"))?;
        let (name, key) = lhs
            .split_once('.')
            .with_context(|| format!("--method-opt {f:?}: expected NAME.KEY=VALUE"))?;
        let entry = method_entry(name).with_context(|| format!("--method-opt {f:?}"))?;
        if key.is_empty() {
            bail!("--method-opt {f:?}: empty option name");
        }
        if entry.options.is_empty() {
            bail!("--method-opt {f:?}: method {name} takes no options");
        }
        let v = serde_json::from_str(value)
            .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        out.entry(name.to_string())
            .or_default()
            .insert(key.to_string(), v);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_method_is_found_by_name_and_helped() {
        let help = methods_help();
        for e in REGISTRY {
            assert_eq!(method_entry(e.name).unwrap().name, e.name);
            assert!(help.contains(e.name) && !e.help.is_empty());
        }
        let names = method_names();
        let mut unique = names.clone();
        unique.dedup();
        assert_eq!(names, unique);
        assert!(
            method_entry("nope")
                .unwrap_err()
                .to_string()
                .contains("known: cofl")
        );
    }

    #[test]
    fn method_options_parse_per_method_and_reject_unknown_names() {
        let o =
            parse_method_opts(&["planner.grid=64".into(), "planner.margin_px=4.5".into()]).unwrap();
        assert_eq!(o["planner"]["grid"], serde_json::json!(64));
        assert_eq!(o["planner"]["margin_px"], serde_json::json!(4.5));
        for bad in [
            "planner",
            "nope.grid=1",
            "planner.=1",
            "gridonly=3",
            "gt.bogus=1",
        ] {
            assert!(parse_method_opts(&[bad.into()]).is_err(), "{bad}");
        }
        let labels = LabelMap::mpcat40();
        let ctx = MethodContext {
            checkpoint: None,
            settings: MethodSettings::default(),
            labels: &labels,
            options: &o["planner"],
            vlm: &VlmOptions::default(),
        };
        let s: PlannerSettings = ctx.options("planner").unwrap();
        assert_eq!((s.grid, s.margin_px), (64, 4.5));
        let mut typo = MethodOptions::new();
        typo.insert("gird".into(), serde_json::json!(3));
        let ctx = MethodContext {
            options: &typo,
            ..ctx
        };
        assert!(ctx.options::<PlannerSettings>("planner").is_err());
        assert!(build_method("planner", &ctx).is_err());
        assert!(method_by_name("cofl", None, MethodSettings::default(), &labels).is_err());
    }
}
