//! Training examples from a dataset directory: image resized for the model, instruction, start,
//! reference trajectory and `N_s` query points with their target vectors, annotated on the fly;
//! deterministic by seed and prefetched on the rayon pool.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};

use image::RgbImage;
use image::imageops::FilterType;
use ndarray::Array2;
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use cofl_annotate::{AnnotateParams, LabelMap, annotate};
use cofl_geom::bilinear::VectorSampler;

use crate::dataset::{Manifest, SampleRecord, read_manifest, read_samples};
use crate::error::{DataError, Result, format_err, io_err};
use crate::sampler::QuerySampler;

/// Which scenes to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// The `train` scenes.
    Train,
    /// The `val` scenes.
    Val,
    /// Every scene.
    All,
}

impl std::str::FromStr for Split {
    type Err = DataError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "all" => Ok(Split::All),
            o => Err(DataError::Config(format!(
                "unknown split {o:?} (expected train, val or all)"
            ))),
        }
    }
}

/// How examples are built.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoaderConfig {
    /// Side of the square image given to the model (default 224; bilinear resize).
    pub image_size: usize,
    /// `N_s`, queries per example (default 1000, the paper's). 0 with no goal grid, hint or
    /// semantic grid: trajectory examples only (nothing annotated, no semantic map read).
    pub queries: usize,
    /// Query sampler (default stratified 16 × 16).
    pub sampler: QuerySampler,
    /// Seed of the query sampling and shuffling.
    pub seed: u64,
    /// Shuffle the sample order every epoch.
    pub shuffle: bool,
    /// Examples computed ahead (in chunks on the loader's own thread pool).
    pub prefetch: usize,
    /// Threads of the loader's own pool (at least 1). The loader does not use the global rayon
    /// pool: the training step's kernels do, and an example computed there would stall a step
    /// that waits for its kernels' tasks behind it.
    pub workers: usize,
    /// Side of the goal grid of [`Example::goal_grid`] (0: none).
    pub goal_grid: usize,
    /// Paint the true goal into every view ([`crate::hint`]; the goal-input diagnostic).
    pub goal_hint: bool,
    /// With [`Self::goal_hint`]: `0` paints the goal band itself ([`crate::hint::paint_goal_hint`]);
    /// `g > 0` paints the cells of a `g × g` grid that hold goal pixels
    /// ([`crate::hint::paint_cell_hint`]), the format of a goal predictor's output.
    pub goal_hint_cells: usize,
    /// With [`Self::goal_hint_cells`] `> 0`: the probability that an example's painted cells are
    /// jittered ([`crate::hint_jitter`], drawn from the example's seed; data augmentation; 0:
    /// never).
    pub hint_jitter: f64,
    /// Side of the grid of [`Example::semantic`] (0: none).
    pub semantic_grid: usize,
    /// Mirror a seeded half of the examples left to right ([`crate::mirror`]; data augmentation).
    pub mirror: bool,
    /// Translate a seeded half of the examples by up to this fraction of the view, in whole cells
    /// of their grids ([`crate::shift`]; data augmentation; 0: never).
    pub shift: f64,
    /// What a shift must keep inside ([`crate::shift::ShiftRule`]).
    pub shift_rule: crate::shift::ShiftRule,
    /// Recorded grounder hints ([`crate::hint_table`], of the `goal_hint_cells` grid): with
    /// [`Self::goal_hint_cells`] `> 0`, a seeded share ([`Self::hint_table_share`]) of the
    /// examples the table records paint its cells instead of the true goal's (not jittered).
    /// Not serialised (a training configuration names the file).
    #[serde(skip)]
    pub hint_table: Option<Arc<crate::hint_table::HintTable>>,
    /// With [`Self::hint_table`]: the probability that a recorded example paints the table's
    /// cells.
    pub hint_table_share: f64,
    /// With [`Self::hint_table`]: only recorded hints whose most probable cell is one of the
    /// true goal's cells are painted (a grounder's hits: how much of the goal, and what else,
    /// it paints), the others keep the true goal's cells.
    pub hint_table_hits_only: bool,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            image_size: 224,
            queries: 1000,
            sampler: QuerySampler::default(),
            seed: 0,
            shuffle: true,
            prefetch: 32,
            workers: 1,
            goal_grid: 0,
            goal_hint: false,
            goal_hint_cells: 0,
            hint_jitter: 0.0,
            semantic_grid: 0,
            mirror: false,
            shift: 0.0,
            shift_rule: crate::shift::ShiftRule::Category,
            hint_table: None,
            hint_table_share: 0.0,
            hint_table_hits_only: false,
        }
    }
}

/// One training example.
#[derive(Debug, Clone)]
pub struct Example {
    /// Sample id.
    pub id: String,
    /// The view, resized to `image_size²`.
    pub image: RgbImage,
    /// Instruction text.
    pub instruction: String,
    /// Start, normalized.
    pub start: [f64; 2],
    /// Reference trajectory, normalized.
    pub trajectory: Vec<[f32; 2]>,
    /// Query points, normalized.
    pub queries: Vec<[f32; 2]>,
    /// `V*` bilinearly sampled at the queries.
    pub targets: Vec<[f32; 2]>,
    /// With [`LoaderConfig::goal_grid`] `= g > 0`: the share of the goal's source pixels in each
    /// cell of a `g × g` grid over the view, row-major (sums to 1); empty otherwise.
    pub goal_grid: Vec<f32>,
    /// With [`LoaderConfig::semantic_grid`] `= g > 0`: the semantic label at the centre of each
    /// cell of a `g × g` grid over the view, row-major; empty otherwise.
    pub semantic: Vec<u16>,
    /// The label indices of the target's category (for a target-category loss).
    pub target_labels: Vec<u16>,
}

/// The label of `semantic` at the centre of each cell of a `g × g` grid, row-major (cell
/// `(i, j)` reads pixel `(⌊(i + ½)·H/g⌋, ⌊(j + ½)·W/g⌋)`).
pub fn semantic_grid(semantic: &Array2<u16>, g: usize) -> Vec<u16> {
    let (h, w) = semantic.dim();
    let mut out = Vec::with_capacity(g * g);
    for i in 0..g {
        let r = (((2 * i + 1) * h) / (2 * g)).min(h.saturating_sub(1));
        for j in 0..g {
            let c = (((2 * j + 1) * w) / (2 * g)).min(w.saturating_sub(1));
            out.push(semantic[[r, c]]);
        }
    }
    out
}

/// The share of the `true` pixels of `sources` in each cell of a `g × g` grid, row-major (cell
/// `(i, j)` covers rows `[i·H/g, (i+1)·H/g)` and columns `[j·W/g, (j+1)·W/g)`); all zero when
/// there are none.
pub fn goal_grid(sources: &Array2<bool>, g: usize) -> Vec<f32> {
    let (h, w) = sources.dim();
    let mut out = vec![0.0f32; g * g];
    let mut n = 0usize;
    for ((r, c), &s) in sources.indexed_iter() {
        if s {
            out[(r * g / h) * g + c * g / w] += 1.0;
            n += 1;
        }
    }
    if n > 0 {
        out.iter_mut().for_each(|v| *v /= n as f32);
    }
    out
}

/// An opened dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    manifest: Manifest,
    samples: Vec<SampleRecord>,
    labels: LabelMap,
    annotate: AnnotateParams,
}

impl Dataset {
    /// Open `root` (reads `manifest.json` and `samples.jsonl`).
    pub fn open(root: &Path) -> Result<Self> {
        let manifest = read_manifest(root)?;
        let samples = read_samples(root)?;
        let labels = LabelMap::new(manifest.labels.clone())?;
        let annotate = manifest
            .generator
            .as_ref()
            .map(|g| g.samples.annotate.clone())
            .unwrap_or_default();
        Ok(Self {
            root: root.to_path_buf(),
            manifest,
            samples,
            labels,
            annotate,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Every sample.
    pub fn samples(&self) -> &[SampleRecord] {
        &self.samples
    }

    /// The label table.
    pub fn labels(&self) -> &LabelMap {
        &self.labels
    }

    /// The dataset directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The samples of a split.
    pub fn split(&self, split: Split) -> Vec<&SampleRecord> {
        let in_split = |scene: &str| match split {
            Split::All => true,
            Split::Train => self
                .manifest
                .splits
                .get("train")
                .is_some_and(|v| v.iter().any(|s| s == scene)),
            Split::Val => self
                .manifest
                .splits
                .get("val")
                .is_some_and(|v| v.iter().any(|s| s == scene)),
        };
        self.samples.iter().filter(|s| in_split(&s.scene)).collect()
    }

    /// The annotation parameters the generator used (defaults for imported sets).
    pub fn annotate_params(&self) -> &AnnotateParams {
        &self.annotate
    }

    /// Read a sample's semantic map.
    pub fn semantic(&self, rec: &SampleRecord) -> Result<Array2<u16>> {
        read_semantic(&self.root.join(&rec.semantic))
    }

    /// Read a sample's RGB view.
    pub fn image(&self, rec: &SampleRecord) -> Result<RgbImage> {
        let p = self.root.join(&rec.image);
        Ok(image::open(&p).map_err(|e| io_err(&p, e))?.to_rgb8())
    }

    /// Build the example of `rec`: annotate its semantic map (the sample's target) — or read the
    /// cached float16 field — resize the image, draw queries with `rng_seed` and sample `V*` at
    /// them.
    pub fn example(
        &self,
        rec: &SampleRecord,
        cfg: &LoaderConfig,
        rng_seed: u64,
    ) -> Result<Example> {
        if cfg.queries == 0 && cfg.goal_grid == 0 && !cfg.goal_hint && cfg.semantic_grid == 0 {
            return self.trajectory_example(rec, cfg);
        }
        let mut hint = None;
        let mut labels = Vec::new();
        let (flow, goal) = match &rec.field {
            Some(f) if cfg.goal_grid == 0 && !cfg.goal_hint => {
                if cfg.semantic_grid > 0 {
                    labels = semantic_grid(&self.semantic(rec)?, cfg.semantic_grid);
                }
                (crate::f16npy::read(&self.root.join(f))?, Vec::new())
            }
            _ => {
                let semantic = self.semantic(rec)?;
                if cfg.semantic_grid > 0 {
                    labels = semantic_grid(&semantic, cfg.semantic_grid);
                }
                let a = annotate(&semantic.view(), &self.labels, &rec.target, &self.annotate)?;
                let goal = if cfg.goal_grid > 0 {
                    goal_grid(&a.goal.sources, cfg.goal_grid)
                } else {
                    Vec::new()
                };
                if cfg.goal_hint {
                    hint = Some((a.goal.sources, a.free));
                }
                (a.flow, goal)
            }
        };
        let mut img = self.image(rec)?;
        if let Some((sources, free)) = &hint {
            if cfg.goal_hint_cells > 0 {
                let mut cells = crate::hint::goal_cells(sources, cfg.goal_hint_cells);
                if let Some(recorded) = self.recorded_hint(rec, cfg, &cells, rng_seed)? {
                    cells = recorded;
                } else if cfg.hint_jitter > 0.0 {
                    let mut rng =
                        rand_chacha::ChaCha8Rng::seed_from_u64(rng_seed ^ 0x6A09_E667_F3BC_C908);
                    if rand::RngExt::random_bool(&mut rng, cfg.hint_jitter.min(1.0)) {
                        cells =
                            crate::hint_jitter::jitter_cells(&cells, cfg.goal_hint_cells, &mut rng);
                    }
                }
                crate::hint::paint_cell_hint(&mut img, &cells, cfg.goal_hint_cells);
            } else {
                crate::hint::paint_goal_hint(&mut img, sources, free);
            }
        }
        let image =
            if img.width() as usize == cfg.image_size && img.height() as usize == cfg.image_size {
                img
            } else {
                image::imageops::resize(
                    &img,
                    cfg.image_size as u32,
                    cfg.image_size as u32,
                    FilterType::Triangle,
                )
            };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(rng_seed);
        let queries = cfg.sampler.sample(cfg.queries, &rec.trajectory, &mut rng);
        let sampler =
            VectorSampler::new(flow.view()).map_err(cofl_annotate::AnnotateError::from)?;
        let mut targets = vec![[0.0f32; 2]; queries.len()];
        sampler
            .sample_batch(&queries, &mut targets)
            .map_err(cofl_annotate::AnnotateError::from)?;
        Ok(Example {
            id: rec.id.clone(),
            image,
            instruction: rec.instruction.clone(),
            start: rec.start,
            trajectory: rec.trajectory.clone(),
            queries,
            targets,
            goal_grid: goal,
            semantic: labels,
            target_labels: self
                .labels
                .indices_named(&rec.target.category)
                .into_iter()
                .filter_map(|i| u16::try_from(i).ok())
                .collect(),
        })
    }

    /// The recorded hint ([`LoaderConfig::hint_table`]) that `rec`'s example paints instead of
    /// the true goal's `cells`, if the table records it, the example's seed draws it and (with
    /// [`LoaderConfig::hint_table_hits_only`]) its top cell is a goal cell.
    fn recorded_hint(
        &self,
        rec: &SampleRecord,
        cfg: &LoaderConfig,
        cells: &[bool],
        rng_seed: u64,
    ) -> Result<Option<Vec<bool>>> {
        let Some(table) = &cfg.hint_table else {
            return Ok(None);
        };
        if table.side() != cfg.goal_hint_cells {
            return Err(DataError::Config(format!(
                "a hint table of a {0}×{0} grid cannot hint a model of goal_hint_cells = {1}",
                table.side(),
                cfg.goal_hint_cells
            )));
        }
        let Some((top, painted)) = table.get(&rec.id) else {
            return Ok(None);
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(rng_seed ^ 0xBB67_AE85_84CA_A73B);
        let drawn = rand::RngExt::random_bool(&mut rng, cfg.hint_table_share.clamp(0.0, 1.0));
        let usable =
            painted.contains(&true) && (!cfg.hint_table_hits_only || cells.get(top) == Some(&true));
        Ok((drawn && usable).then_some(painted))
    }

    /// An example without queries, goal grid, hint or semantic grid (the trajectory generators'
    /// input): the view resized, the instruction, the start and the reference trajectory; the
    /// semantic map is not read and nothing is annotated.
    fn trajectory_example(&self, rec: &SampleRecord, cfg: &LoaderConfig) -> Result<Example> {
        let img = self.image(rec)?;
        let s = cfg.image_size as u32;
        let image = if img.width() == s && img.height() == s {
            img
        } else {
            image::imageops::resize(&img, s, s, FilterType::Triangle)
        };
        Ok(Example {
            id: rec.id.clone(),
            image,
            instruction: rec.instruction.clone(),
            start: rec.start,
            trajectory: rec.trajectory.clone(),
            queries: Vec::new(),
            targets: Vec::new(),
            goal_grid: Vec::new(),
            semantic: Vec::new(),
            target_labels: Vec::new(),
        })
    }

    /// The examples of `split` for `epoch`, in a deterministic (optionally shuffled) order,
    /// computed ahead by a background thread on a pool of [`LoaderConfig::workers`] threads of its
    /// own (the order and the examples do not depend on the number of threads).
    pub fn loader(self: &Arc<Self>, split: Split, cfg: &LoaderConfig, epoch: u64) -> Loader {
        self.loader_from(split, cfg, epoch, 0)
    }

    /// [`Dataset::loader`] without its first `skip` examples: the rest of an epoch that a
    /// checkpoint interrupted. Each example depends only on the seed, the epoch and its sample,
    /// never on its position, so these are exactly the examples the whole epoch would yield
    /// after its first `skip` (nothing is computed for the skipped ones).
    pub fn loader_from(
        self: &Arc<Self>,
        split: Split,
        cfg: &LoaderConfig,
        epoch: u64,
        skip: usize,
    ) -> Loader {
        let mut order: Vec<usize> = {
            let wanted: std::collections::HashSet<&str> =
                self.split(split).iter().map(|r| r.id.as_str()).collect();
            (0..self.samples.len())
                .filter(|&i| wanted.contains(self.samples[i].id.as_str()))
                .collect()
        };
        if cfg.shuffle {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                cfg.seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            for i in (1..order.len()).rev() {
                order.swap(i, rand::RngExt::random_range(&mut rng, 0..=i));
            }
        }
        order.drain(..skip.min(order.len()));
        let len = order.len();
        let chunk = cfg.prefetch.max(1);
        let (tx, rx) = sync_channel::<Result<Example>>(chunk * 2);
        let ds = Arc::clone(self);
        let cfg = cfg.clone();
        std::thread::spawn(move || {
            let one = |i: usize| -> Result<Example> {
                let seed = cfg.seed
                    ^ epoch.wrapping_mul(0xD1B5_4A32_D192_ED03)
                    ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                let e = ds.example(&ds.samples[i], &cfg, seed)?;
                let e = if cfg.mirror && crate::mirror::mirror_pick(seed) {
                    e.mirrored()
                } else {
                    e
                };
                Ok(
                    match crate::shift::pick_shift(&e, cfg.shift, cfg.shift_rule, seed) {
                        Some((dx, dy)) => e.shifted(dx, dy),
                        None => e,
                    },
                )
            };
            // One worker: this thread itself. More: a pool of their own (if it cannot be built,
            // this thread alone).
            let pool = (cfg.workers > 1)
                .then(|| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(cfg.workers)
                        .thread_name(|i| format!("cofl-loader-{i}"))
                        .build()
                        .ok()
                })
                .flatten();
            for part in order.chunks(chunk) {
                let batch: Vec<Result<Example>> = match &pool {
                    Some(p) => p.install(|| part.par_iter().map(|&i| one(i)).collect()),
                    None => part.iter().map(|&i| one(i)).collect(),
                };
                for ex in batch {
                    if tx.send(ex).is_err() {
                        return; // the consumer hung up
                    }
                }
            }
        });
        Loader { rx, remaining: len }
    }
}

/// Prefetching iterator of examples (see [`Dataset::loader`]).
pub struct Loader {
    rx: Receiver<Result<Example>>,
    remaining: usize,
}

impl Iterator for Loader {
    type Item = Result<Example>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.remaining == 0 {
            return None;
        }
        self.remaining -= 1;
        self.rx.recv().ok()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.remaining, Some(self.remaining))
    }
}

/// Read an 8- or 16-bit grayscale semantic PNG.
pub fn read_semantic(path: &Path) -> Result<Array2<u16>> {
    let img = image::open(path).map_err(|e| io_err(path, e))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data: Vec<u16> = match img {
        image::DynamicImage::ImageLuma8(g) => g.into_raw().into_iter().map(u16::from).collect(),
        image::DynamicImage::ImageLuma16(g) => g.into_raw(),
        other => {
            return Err(format_err(
                path,
                format!(
                    "a {:?} image is not a semantic map (expected 8/16-bit grayscale)",
                    other.color()
                ),
            ));
        }
    };
    Array2::from_shape_vec((h, w), data).map_err(|e| format_err(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn semantic_grid_reads_each_cell_centre() {
        let sem = Array2::from_shape_fn((8, 12), |(r, c)| (r * 100 + c) as u16);
        // 4 × 4 cells of 2 × 3 pixels: centres at rows 1, 3, 5, 7 and columns 1, 4, 7, 10.
        let g = semantic_grid(&sem, 4);
        let want: Vec<u16> = [1, 3, 5, 7]
            .iter()
            .flat_map(|r| [1, 4, 7, 10].map(|c| (r * 100 + c) as u16))
            .collect();
        assert_eq!(g, want);
        assert_eq!(semantic_grid(&sem, 1), vec![4 * 100 + 6]);
    }

    #[test]
    fn goal_grid_counts_the_share_of_sources_per_cell() {
        let mut s = Array2::from_elem((8, 12), false);
        s[[0, 0]] = true; // cell (0, 0)
        s[[7, 11]] = true; // cell (3, 3)
        s[[7, 10]] = true; // cell (3, 3)
        s[[4, 6]] = true; // cell (2, 2)
        let g = goal_grid(&s, 4);
        assert_eq!(g.len(), 16);
        assert!((g.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(g[0], 0.25);
        assert_eq!(g[3 * 4 + 3], 0.5);
        assert_eq!(g[2 * 4 + 2], 0.25);
        assert!(
            goal_grid(&Array2::from_elem((5, 5), false), 3)
                .iter()
                .all(|&v| v == 0.0)
        );
    }
}
