//! The on-disk dataset: synthesis (sharded, resumable), merging, reading, statistics.
//!
//! Layout of a dataset directory (all paths in JSON are relative to it):
//!
//! ```text
//! manifest.json                     format, version, generator config, label table, image size,
//!                                   counts, per-category counts, splits {"train": [...], "val": [...]}
//! samples.jsonl                     one JSON object per sample (see `SampleRecord`)
//! scenes/<scene>/scene.json         the metric scene (rooms, walls, doors, objects)
//! scenes/<scene>/samples.jsonl      the scene's samples (merged into the top-level file)
//! scenes/<scene>/views/<view>.png       RGB view
//! scenes/<scene>/views/<view>_sem.png   semantic map (8-bit grayscale, mpcat40 indices)
//! scenes/<scene>/views/<view>.json      camera calibration (intrinsics, extrinsics, homography)
//! ```
//!
//! A scene directory appears atomically (written under a hidden name, then renamed), so an
//! interrupted `synth` resumes by skipping the scenes that exist; `samples.jsonl` and
//! `manifest.json` are rebuilt from the scene directories at the end.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use rand::SeedableRng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use cofl_annotate::instruction::Meaning;
use cofl_annotate::{LabelEntry, LabelMap, TargetSpec, vocabulary_for};

use crate::error::{DataError, Result, format_err, io_err};
use crate::render::{HeightField, HeightFieldConfig, RenderConfig, ViewKind, render_region_views};
use crate::samples::{SampleConfig, samples_for_view};
use crate::scene_gen::{SceneConfig, generate_scene, region_bounds};

/// Name of the format in `manifest.json`.
pub const FORMAT: &str = "cofl-dataset";
/// Version of the format.
pub const FORMAT_VERSION: u32 = 1;

/// Everything that determines a synthetic dataset (with the seed and scene count).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Number of scenes.
    pub scenes: usize,
    /// Master seed; scene `i` is a pure function of (config, seed, i).
    pub seed: u64,
    /// Fraction of scenes in the validation split (scene-wise, default 0.2).
    pub val_fraction: f64,
    /// Room margin around each region's bounds, metres (default 0.3).
    pub region_margin_m: f64,
    /// Scene generator.
    pub scene: SceneConfig,
    /// Rasterisation of scenes for rendering.
    pub heightfield: HeightFieldConfig,
    /// Renderer (image size, views per region, difficulty).
    pub render: RenderConfig,
    /// Samples per view.
    pub samples: SampleConfig,
    /// Also store each sample's annotated flow field as float16 `.npy` (the loader then reads it
    /// instead of annotating; ~200 KB per 224² sample). Default false: annotate at load time.
    pub cache_fields: bool,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            scenes: 10,
            seed: 0,
            val_fraction: 0.2,
            region_margin_m: 0.3,
            scene: SceneConfig::default(),
            heightfield: HeightFieldConfig::default(),
            render: RenderConfig::default(),
            samples: SampleConfig::default(),
            cache_fields: false,
        }
    }
}

/// A shard `K/N`: the scenes `i` with `i mod N == K`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    /// `K`, 0-based.
    pub index: usize,
    /// `N`.
    pub count: usize,
}

impl Shard {
    /// The whole dataset.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Parse `K/N` (0 ≤ K < N).
    pub fn parse(text: &str) -> Result<Self> {
        let bad = || DataError::Config(format!("shard {text:?}: expected K/N with 0 <= K < N"));
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }

    /// The scene indices of this shard among `0..scenes`.
    pub fn scenes(&self, scenes: usize) -> Vec<usize> {
        (self.index..scenes).step_by(self.count).collect()
    }
}

/// One sample as stored in `samples.jsonl` (unknown keys are refused, naming the file and line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleRecord {
    /// `scene/view/k`.
    pub id: String,
    /// Scene id.
    pub scene: String,
    /// Region (room) index in the scene.
    pub region: usize,
    /// View id within the scene (`r02_v3`).
    pub view: String,
    /// `top_down` or `oblique`.
    pub kind: String,
    /// RGB image, relative path.
    pub image: String,
    /// Semantic map, relative path.
    pub semantic: String,
    /// Camera calibration JSON, relative path (absent for imported views without calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<String>,
    /// Image size `[H, W]`.
    pub size: [usize; 2],
    /// Metric scale of the view: pixels per metre on the floor at the image centre (`null` for
    /// imported views without calibration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub px_per_m: Option<f64>,
    /// Instruction text.
    pub instruction: String,
    /// Its structured meaning.
    pub meaning: Meaning,
    /// Annotation target (category, instance, side).
    pub target: TargetSpec,
    /// Start, normalized `(x, y)`.
    pub start: [f64; 2],
    /// Reference trajectory, normalized.
    pub trajectory: Vec<[f32; 2]>,
    /// Cached annotated flow field (float16 `.npy`, `[H, W, 2]`), when the dataset was made with
    /// `cache_fields`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Counts of a dataset or split (the paper's Table II columns).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    /// Scenes.
    pub scenes: usize,
    /// Regions (rooms with at least one view).
    pub regions: usize,
    /// Views.
    pub views: usize,
    /// Samples.
    pub samples: usize,
}

/// `manifest.json` (unknown keys are refused, naming the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// The generator configuration (`null` for imported datasets).
    pub generator: Option<SynthConfig>,
    /// The shard this directory holds, `null` for a whole (or merged) dataset.
    pub shard: Option<Shard>,
    /// Label table (mpcat40 for synthetic data).
    pub labels: Vec<LabelEntry>,
    /// Image size `[H, W]`.
    pub image_size: [usize; 2],
    /// Totals.
    pub counts: Counts,
    /// Per split.
    pub split_counts: BTreeMap<String, Counts>,
    /// Samples per target category.
    pub categories: BTreeMap<String, usize>,
    /// How scenes were assigned to splits.
    pub split_rule: SplitRule,
    /// Scene ids per split: `{"train": [...], "val": [...]}`.
    pub splits: BTreeMap<String, Vec<String>>,
}

/// How scenes are assigned to splits: scene `id` is in `val` when a hash of (`seed`, `id`) falls
/// below `val_fraction` — scene-wise, and independent of sharding and of the other scenes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitRule {
    /// Seed of the hash.
    pub seed: u64,
    /// Fraction of scenes in `val`.
    pub val_fraction: f64,
}

impl SplitRule {
    /// The split (`train` or `val`) of scene `id`.
    pub fn split_of(&self, id: &str) -> &'static str {
        // FNV-1a of the id, then a SplitMix64 finaliser with the seed.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in id.bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        let z = mix(self.seed, h, 0x5EED);
        if ((z >> 11) as f64 / (1u64 << 53) as f64) < self.val_fraction {
            "val"
        } else {
            "train"
        }
    }
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut z = seed
        .wrapping_add(a.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(b.wrapping_mul(0xD1B5_4A32_D192_ED03));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    fs::write(path, bytes).map_err(|e| io_err(path, e))
}

fn png_bytes_rgb(img: &RgbImage, path: &Path) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| io_err(path, e))?;
    Ok(buf)
}

fn png_bytes_gray(img: &GrayImage, path: &Path) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png)
        .map_err(|e| io_err(path, e))?;
    Ok(buf)
}

/// Generate, render, annotate and write scene `index` into `root/scenes/<id>` (atomically).
/// Returns the number of samples written; an existing scene directory is left as it is.
pub fn synth_scene(root: &Path, cfg: &SynthConfig, index: usize) -> Result<usize> {
    let scene = generate_scene(&cfg.scene, cfg.seed, index);
    let scenes_dir = root.join("scenes");
    let final_dir = scenes_dir.join(&scene.id);
    if final_dir.join("samples.jsonl").exists() {
        return Ok(0);
    }
    let stage = scenes_dir.join(format!(".{}.partial-{}", scene.id, std::process::id()));
    if stage.exists() {
        fs::remove_dir_all(&stage).map_err(|e| io_err(&stage, e))?;
    }
    fs::create_dir_all(stage.join("views")).map_err(|e| io_err(&stage, e))?;
    let result = write_scene_into(&stage, &scene, cfg, index);
    if result.is_err() {
        fs::remove_dir_all(&stage).ok();
        return result;
    }
    fs::rename(&stage, &final_dir).map_err(|e| io_err(&final_dir, e))?;
    result
}

fn write_scene_into(
    stage: &Path,
    scene: &crate::scene::Scene,
    cfg: &SynthConfig,
    index: usize,
) -> Result<usize> {
    let labels = LabelMap::mpcat40();
    let vocab = vocabulary_for(&labels)?;
    let scene_json = serde_json::to_string(scene).map_err(|e| io_err(stage, e))?;
    write_file(&stage.join("scene.json"), scene_json.as_bytes())?;
    let hf = HeightField::build(scene, &cfg.heightfield);
    let mut lines = String::new();
    for room in 0..scene.rooms.len() {
        let bounds = region_bounds(scene, room, cfg.region_margin_m);
        let views = render_region_views(
            scene,
            &hf,
            bounds,
            &cfg.render,
            mix(cfg.seed, index as u64, room as u64),
        );
        for view in views {
            let vid = format!("r{room:02}_v{}", view.index);
            let rel = |suffix: &str| format!("scenes/{}/views/{vid}{suffix}", scene.id);
            let (h, w) = view.semantic.dim();
            let img_path = stage.join("views").join(format!("{vid}.png"));
            write_file(&img_path, &png_bytes_rgb(&view.rgb, &img_path)?)?;
            let sem_path = stage.join("views").join(format!("{vid}_sem.png"));
            let sem = GrayImage::from_fn(w as u32, h as u32, |x, y| {
                image::Luma([view.semantic[[y as usize, x as usize]].min(255) as u8])
            });
            write_file(&sem_path, &png_bytes_gray(&sem, &sem_path)?)?;
            let cal_path = stage.join("views").join(format!("{vid}.json"));
            let cal =
                serde_json::to_string_pretty(&view.camera).map_err(|e| io_err(&cal_path, e))?;
            write_file(&cal_path, cal.as_bytes())?;
            let px_per_m = floor_scale(&view.camera);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(mix(
                cfg.seed ^ 0xA11CE,
                index as u64,
                (room * 64 + view.index) as u64,
            ));
            let samples = samples_for_view(
                &view.semantic.view(),
                &labels,
                &vocab,
                &cfg.samples,
                &mut rng,
            )?;
            for (k, (s, ann)) in samples.into_iter().enumerate() {
                let field = if cfg.cache_fields {
                    let fdir = stage.join("fields");
                    fs::create_dir_all(&fdir).map_err(|e| io_err(&fdir, e))?;
                    let fpath = fdir.join(format!("{vid}_{k}.npy"));
                    write_file(&fpath, &crate::f16npy::encode(&ann.flow))?;
                    Some(format!("scenes/{}/fields/{vid}_{k}.npy", scene.id))
                } else {
                    None
                };
                let rec = SampleRecord {
                    id: format!("{}/{vid}/{k}", scene.id),
                    scene: scene.id.clone(),
                    region: room,
                    view: vid.clone(),
                    kind: match view.kind {
                        ViewKind::TopDown => "top_down".into(),
                        ViewKind::Oblique => "oblique".into(),
                    },
                    image: rel(".png"),
                    semantic: rel("_sem.png"),
                    calibration: Some(rel(".json")),
                    size: [h, w],
                    px_per_m,
                    instruction: s.instruction,
                    meaning: s.meaning,
                    target: s.target,
                    start: s.start,
                    trajectory: s.trajectory,
                    field,
                };
                lines.push_str(&serde_json::to_string(&rec).map_err(|e| io_err(stage, e))?);
                lines.push('\n');
            }
        }
    }
    let n = lines.lines().count();
    write_file(&stage.join("samples.jsonl"), lines.as_bytes())?;
    Ok(n)
}

/// Pixels per metre on the floor at the image centre of a view (mean of the x and y directions).
fn floor_scale(cam: &crate::render::Camera) -> Option<f64> {
    let p = cam.floor_point(cam.cx, cam.cy)?;
    let o = cam.project_floor(p[0], p[1])?;
    let ex = cam.project_floor(p[0] + 1.0, p[1])?;
    let ey = cam.project_floor(p[0], p[1] + 1.0)?;
    let d = |a: [f64; 2]| (a[0] - o[0]).hypot(a[1] - o[1]);
    Some(0.5 * (d(ex) + d(ey)))
}

/// Synthesize the scenes of `shard` into `root` (scenes in parallel on the rayon pool; existing
/// scenes are skipped), then rebuild `samples.jsonl` and `manifest.json`. `progress(done, total)`
/// is called after each scene.
pub fn synth(
    root: &Path,
    cfg: &SynthConfig,
    shard: Shard,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest> {
    validate_config(cfg)?;
    check_compatible(root, cfg, shard)?;
    fs::create_dir_all(root.join("scenes")).map_err(|e| io_err(root, e))?;
    record_generator(root, cfg, shard)?;
    crate::outdir::remove_stale_stages(&root.join("scenes"))?;
    let indices = shard.scenes(cfg.scenes);
    let total = indices.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    indices
        .par_iter()
        .map(|&i| {
            let r = synth_scene(root, cfg, i);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, total);
            r
        })
        .collect::<Result<Vec<_>>>()?;
    let expected: Vec<String> = indices.iter().map(|&i| generate_scene_id(i)).collect();
    let rule = SplitRule {
        seed: cfg.seed,
        val_fraction: cfg.val_fraction,
    };
    let manifest = finalize(
        root,
        Some(cfg),
        &LabelMap::mpcat40(),
        rule,
        (shard.count > 1).then_some(shard),
        Some(&expected),
    )?;
    // Finished: the manifest records the generator from now on.
    let g = root.join(GENERATOR_FILE);
    fs::remove_file(&g).map_err(|e| io_err(&g, e))?;
    Ok(manifest)
}

/// The id of scene `index`.
pub fn generate_scene_id(index: usize) -> String {
    format!("scene_{index:05}")
}

/// Largest number of scenes of one synthesis.
pub const MAX_SCENES: usize = 1_000_000;
/// Smallest and largest side of a synthesised view, in pixels (`render.size`, `--size`).
pub const VIEW_SIZE_RANGE: (u32, u32) = (32, 2048);
/// Largest number of oblique views per region (`render.oblique_views`; `--views` is one more).
pub const MAX_OBLIQUE_VIEWS: usize = 63;
/// Largest number of samples per view (`samples.per_view`, `--samples-per-view`).
pub const MAX_SAMPLES_PER_VIEW: usize = 64;

/// Most rooms per synthesised scene (`scene.min_rooms`, `scene.max_rooms`).
pub const MAX_ROOMS: usize = 64;

impl SynthConfig {
    /// Check every key: sizes against their limits, probabilities in `[0, 1]`, lengths positive
    /// and bounded, every `min ≤ max`; the error is one line naming the key (`scene.min_rooms`).
    pub fn validate(&self) -> Result<()> {
        validate_config(self)
    }
}

fn validate_config(cfg: &SynthConfig) -> Result<()> {
    let bad = |m: String| Err(DataError::Config(m));
    let whole = |k: &str, v: usize, lo: usize, hi: usize| -> Result<()> {
        if (lo..=hi).contains(&v) {
            Ok(())
        } else {
            bad(format!(
                "{k} = {v}: expected a whole number in [{lo}, {hi}]"
            ))
        }
    };
    let real = |k: &str, v: f64, lo: f64, hi: f64| -> Result<()> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            bad(format!(
                "{k} = {v}: expected a finite number in [{lo}, {hi}]"
            ))
        }
    };
    let pair = |lo_k: &str, lo: f64, hi_k: &str, hi: f64, min: f64, max: f64| -> Result<()> {
        real(lo_k, lo, min, max)?;
        real(hi_k, hi, lo, max).map_err(|_| {
            DataError::Config(format!(
                "{hi_k} = {hi}: expected a finite number in [{lo_k} = {lo}, {max}]"
            ))
        })
    };
    whole("scenes", cfg.scenes, 1, MAX_SCENES)?;
    let (lo, hi) = VIEW_SIZE_RANGE;
    whole(
        "render.size",
        cfg.render.size as usize,
        lo as usize,
        hi as usize,
    )?;
    whole(
        "render.oblique_views",
        cfg.render.oblique_views,
        0,
        MAX_OBLIQUE_VIEWS,
    )?;
    whole(
        "samples.per_view",
        cfg.samples.per_view,
        1,
        MAX_SAMPLES_PER_VIEW,
    )?;
    real("val_fraction", cfg.val_fraction, 0.0, 1.0)?;
    real("region_margin_m", cfg.region_margin_m, 0.0, 10.0)?;
    let s = &cfg.scene;
    whole("scene.min_rooms", s.min_rooms, 1, MAX_ROOMS)?;
    whole("scene.max_rooms", s.max_rooms, s.min_rooms, MAX_ROOMS).map_err(|_| {
        DataError::Config(format!(
            "scene.max_rooms = {}: expected a whole number in [scene.min_rooms = {}, {MAX_ROOMS}]",
            s.max_rooms, s.min_rooms
        ))
    })?;
    let side = crate::render::MAX_SCENE_SIDE_M;
    pair(
        "scene.min_size_m",
        s.min_size_m,
        "scene.max_size_m",
        s.max_size_m,
        1.0,
        side,
    )?;
    real(
        "scene.min_room_side_m",
        s.min_room_side_m,
        0.5,
        s.max_size_m,
    )?;
    pair(
        "scene.wall_thickness_min_m",
        s.wall_thickness_min_m,
        "scene.wall_thickness_max_m",
        s.wall_thickness_max_m,
        0.01,
        2.0,
    )?;
    real("scene.wall_height_m", s.wall_height_m, 0.1, 20.0)?;
    pair(
        "scene.door_width_min_m",
        s.door_width_min_m,
        "scene.door_width_max_m",
        s.door_width_max_m,
        0.1,
        10.0,
    )?;
    real("scene.door_clear_m", s.door_clear_m, 0.0, 10.0)?;
    real("scene.corridor_prob", s.corridor_prob, 0.0, 1.0)?;
    pair(
        "scene.corridor_width_min_m",
        s.corridor_width_min_m,
        "scene.corridor_width_max_m",
        s.corridor_width_max_m,
        0.1,
        10.0,
    )?;
    real("scene.extra_door_prob", s.extra_door_prob, 0.0, 1.0)?;
    real("scene.furniture_density", s.furniture_density, 0.0, 4.0)?;
    real("scene.clearance_m", s.clearance_m, 0.0, 10.0)?;
    real("scene.path_width_m", s.path_width_m, 0.0, 10.0)?;
    real("scene.px_per_m", s.px_per_m, 1.0, 1000.0)?;
    let h = &cfg.heightfield;
    real("heightfield.px_per_m", h.px_per_m, 1.0, 500.0)?;
    real("heightfield.wall_cut_height", h.wall_cut_height, 0.0, 20.0)?;
    real(
        "heightfield.ambient_occlusion",
        h.ambient_occlusion,
        0.0,
        10.0,
    )?;
    crate::render::check_scene_extent(
        "scene.max_size_m, heightfield.px_per_m: ",
        s.max_size_m,
        s.max_size_m,
        h.px_per_m,
    )
    .map_err(DataError::Config)?;
    let r = &cfg.render;
    let [p0, p1] = r.pitch_range_deg;
    pair(
        "render.pitch_range_deg[0]",
        p0,
        "render.pitch_range_deg[1]",
        p1,
        1.0,
        90.0,
    )?;
    real("render.fov_deg", r.fov_deg, 1.0, 170.0)?;
    real("render.topdown_fov_deg", r.topdown_fov_deg, 1.0, 170.0)?;
    real("render.difficulty", r.difficulty, 0.0, 1.0)?;
    let sm = &cfg.samples;
    real("samples.side_probability", sm.side_probability, 0.0, 1.0)?;
    whole(
        "samples.min_target_pixels",
        sm.min_target_pixels,
        0,
        (hi as usize) * (hi as usize),
    )?;
    cfg.samples.annotate.validate()?;
    Ok(())
}

/// The generator configuration of an unfinished synthesis, written before its first scene.
const GENERATOR_FILE: &str = "generator.json";

/// `generator.json`: the configuration and shard of an unfinished synthesis.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GeneratorRecord {
    generator: SynthConfig,
    shard: Option<Shard>,
}

/// Whether two configurations generate the same scenes (the scene count and the validation
/// fraction may change between invocations: a dataset can be extended).
fn same_generator(a: &SynthConfig, b: &SynthConfig) -> bool {
    a.seed == b.seed
        && a.scene == b.scene
        && a.heightfield == b.heightfield
        && a.render == b.render
        && a.samples == b.samples
}

fn shard_name(s: Option<Shard>) -> String {
    s.map_or("the whole dataset".into(), |s| {
        format!("shard {}/{}", s.index, s.count)
    })
}

/// Read `generator.json` (also in its older form, the bare configuration without a shard).
fn read_generator(path: &Path) -> Result<(SynthConfig, Option<Option<Shard>>)> {
    let text = fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    if let Ok(r) = serde_json::from_str::<GeneratorRecord>(&text) {
        return Ok((r.generator, Some(r.shard)));
    }
    let cfg: SynthConfig =
        serde_json::from_str(&text).map_err(|e| format_err(path, e.to_string()))?;
    Ok((cfg, None))
}

/// Record `cfg` and `shard` in `root/generator.json` before the first scene is written (removed
/// once the synthesis finishes and the manifest records them); [`check_compatible`] has already
/// refused a directory started with another generator or shard.
fn record_generator(root: &Path, cfg: &SynthConfig, shard: Shard) -> Result<()> {
    let path = root.join(GENERATOR_FILE);
    if path.exists() {
        return Ok(());
    }
    let rec = GeneratorRecord {
        generator: cfg.clone(),
        shard: (shard.count > 1).then_some(shard),
    };
    let text = serde_json::to_string_pretty(&rec).map_err(|e| io_err(&path, e))?;
    atomic_write(&path, text.as_bytes())
}

/// Refuse an output directory that holds a dataset (or scene folders) made by another generator
/// configuration or another shard, or by `data import`/`data merge` of other data, so that a
/// resumed synthesis never mixes scenes of two origins. Nothing is created before this check.
fn check_compatible(root: &Path, cfg: &SynthConfig, shard: Shard) -> Result<()> {
    let out = |why: String| {
        DataError::Config(format!(
            "--out {}: {why}; use a new --out directory",
            root.display()
        ))
    };
    if !root.exists() {
        return Ok(());
    }
    if !root.is_dir() {
        return Err(out("is not a directory".into()));
    }
    let want = (shard.count > 1).then_some(shard);
    let manifest = root.join("manifest.json");
    let generator = root.join(GENERATOR_FILE);
    if manifest.exists() {
        let m = read_manifest(root)?;
        match &m.generator {
            None => {
                return Err(out(
                    "holds an imported dataset (manifest.json records no generator)".into(),
                ));
            }
            Some(g) if !same_generator(g, cfg) => {
                return Err(out(format!(
                    "holds a dataset made with a different generator configuration (seed {})",
                    g.seed
                )));
            }
            Some(_) if m.shard != want => {
                return Err(out(format!(
                    "holds {} of this generator, not {}",
                    shard_name(m.shard),
                    shard_name(want)
                )));
            }
            Some(_) => {}
        }
    }
    if generator.exists() {
        let (g, s) = read_generator(&generator)?;
        if !same_generator(&g, cfg) {
            return Err(out(format!(
                "holds an unfinished synthesis with a different generator configuration (seed {}, {})",
                g.seed,
                generator.display()
            )));
        }
        if let Some(s) = s
            && s != want
        {
            return Err(out(format!(
                "holds an unfinished synthesis of {}, not {}",
                shard_name(s),
                shard_name(want)
            )));
        }
    }
    if !manifest.exists() && !generator.exists() {
        let scenes = root.join("scenes");
        let has_scenes = fs::read_dir(&scenes).is_ok_and(|rd| {
            rd.flatten()
                .any(|e| !e.file_name().to_string_lossy().starts_with('.'))
        });
        if has_scenes {
            return Err(out(
                "holds scene folders but neither manifest.json nor generator.json (scenes of an unknown generator)".into(),
            ));
        }
    }
    Ok(())
}

/// Read `manifest.json`.
pub fn read_manifest(root: &Path) -> Result<Manifest> {
    let path = root.join("manifest.json");
    let text = fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
    let m: Manifest = serde_json::from_str(&text).map_err(|e| format_err(&path, e.to_string()))?;
    if m.format != FORMAT || m.version != FORMAT_VERSION {
        return Err(format_err(
            &path,
            format!("not a {FORMAT} v{FORMAT_VERSION} manifest"),
        ));
    }
    Ok(m)
}

/// Read every sample of `samples.jsonl`.
pub fn read_samples(root: &Path) -> Result<Vec<SampleRecord>> {
    read_jsonl(&root.join("samples.jsonl"))
}

fn read_jsonl(path: &Path) -> Result<Vec<SampleRecord>> {
    let text = fs::read_to_string(path).map_err(|e| io_err(path, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| format_err(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

/// Rebuild `samples.jsonl` and `manifest.json` of `root` from its scene directories (sorted by
/// id), assigning splits with `rule`. `expected`, when given, lists the scene ids that must be
/// present.
pub fn finalize(
    root: &Path,
    cfg: Option<&SynthConfig>,
    labels: &LabelMap,
    rule: SplitRule,
    shard: Option<Shard>,
    expected: Option<&[String]>,
) -> Result<Manifest> {
    let scenes_dir = root.join("scenes");
    let mut ids: Vec<String> = fs::read_dir(&scenes_dir)
        .map_err(|e| io_err(&scenes_dir, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    ids.sort();
    if let Some(exp) = expected
        && let Some(missing) = exp.iter().find(|e| !ids.contains(e))
    {
        return Err(format_err(
            &scenes_dir.join(missing),
            "scene missing after synthesis",
        ));
    }
    let mut all = String::new();
    let mut counts = Counts::default();
    let mut split_counts: BTreeMap<String, Counts> = BTreeMap::new();
    let mut categories: BTreeMap<String, usize> = BTreeMap::new();
    let mut splits: BTreeMap<String, Vec<String>> =
        BTreeMap::from([("train".into(), vec![]), ("val".into(), vec![])]);
    let mut image_size = [0, 0];
    for id in &ids {
        let frag = scenes_dir.join(id).join("samples.jsonl");
        let records = read_jsonl(&frag)?;
        let split = rule.split_of(id).to_string();
        let mut regions = std::collections::BTreeSet::new();
        let mut views = std::collections::BTreeSet::new();
        let view_dir = scenes_dir.join(id).join("views");
        if let Ok(rd) = fs::read_dir(&view_dir) {
            for e in rd.flatten() {
                let n = e.file_name().to_string_lossy().into_owned();
                if let Some(v) = n.strip_suffix("_sem.png") {
                    views.insert(v.to_string());
                    regions.insert(v.split('_').next().unwrap_or("").to_string());
                }
            }
        }
        for r in &records {
            *categories.entry(r.target.category.clone()).or_default() += 1;
            image_size = r.size;
            all.push_str(&serde_json::to_string(r).map_err(|e| io_err(&frag, e))?);
            all.push('\n');
        }
        for c in [&mut counts, split_counts.entry(split.clone()).or_default()] {
            c.scenes += 1;
            c.regions += regions.len();
            c.views += views.len();
            c.samples += records.len();
        }
        splits.entry(split).or_default().push(id.clone());
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        version: FORMAT_VERSION,
        generator: cfg.cloned(),
        shard,
        labels: labels.entries().to_vec(),
        image_size,
        counts,
        split_counts,
        categories,
        split_rule: rule,
        splits,
    };
    atomic_write(&root.join("samples.jsonl"), all.as_bytes())?;
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| io_err(root, e))?;
    atomic_write(&root.join("manifest.json"), text.as_bytes())?;
    Ok(manifest)
}

/// Write a file atomically (temporary name in the same directory, then rename).
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("partial-{}", std::process::id()));
    let mut f = fs::File::create(&tmp).map_err(|e| io_err(&tmp, e))?;
    f.write_all(bytes).map_err(|e| io_err(&tmp, e))?;
    drop(f);
    fs::rename(&tmp, path).map_err(|e| io_err(path, e))
}

/// Join the shard directories of one synthesis into the new dataset `out`: every shard `K/N` of
/// the generator exactly once (all sharing one generator configuration), copied into a stage that
/// is renamed onto `out` at the end; the manifest is rebuilt as a single run would have written
/// it. `out` must not exist or be empty: a merge never adds to another dataset.
pub fn merge(out: &Path, shards: &[PathBuf]) -> Result<Manifest> {
    if shards.is_empty() {
        return Err(DataError::Config(
            "merge needs at least one input directory".into(),
        ));
    }
    let mut cfg: Option<SynthConfig> = None;
    let mut rule: Option<SplitRule> = None;
    let mut labels: Option<Vec<LabelEntry>> = None;
    let mut seen: BTreeMap<usize, &PathBuf> = BTreeMap::new();
    let mut count: Option<usize> = None;
    let mut canon: Vec<PathBuf> = Vec::new();
    for dir in shards {
        let mpath = dir.join("manifest.json");
        let m = read_manifest(dir)?;
        let c = fs::canonicalize(dir).map_err(|e| io_err(dir, e))?;
        if canon.contains(&c) {
            return Err(format_err(dir, "given twice"));
        }
        canon.push(c);
        let Some(sh) = m.shard else {
            return Err(format_err(
                &mpath,
                "records no shard (a whole or imported dataset); merge joins the shards K/N of one synthesis",
            ));
        };
        match count {
            None => count = Some(sh.count),
            Some(n) if n == sh.count => {}
            Some(n) => {
                return Err(format_err(
                    &mpath,
                    format!(
                        "holds shard {}/{}, but the first shard is of {n}",
                        sh.index, sh.count
                    ),
                ));
            }
        }
        if let Some(prev) = seen.insert(sh.index, dir) {
            return Err(format_err(
                &mpath,
                format!(
                    "holds shard {}/{}, as {} does",
                    sh.index,
                    sh.count,
                    prev.display()
                ),
            ));
        }
        match &labels {
            None => labels = Some(m.labels.clone()),
            Some(l) if *l == m.labels => {}
            Some(_) => {
                return Err(format_err(
                    &mpath,
                    "label table differs from the first shard",
                ));
            }
        }
        match rule {
            None => rule = Some(m.split_rule),
            Some(r) if r == m.split_rule => {}
            Some(_) => {
                return Err(format_err(
                    &mpath,
                    "split rule differs from the first shard",
                ));
            }
        }
        match (&cfg, m.generator) {
            (None, Some(g)) => cfg = Some(g),
            (Some(a), Some(b)) if same_generator(a, &b) => {}
            _ => {
                return Err(format_err(
                    &mpath,
                    "generator configuration differs from the first shard",
                ));
            }
        }
    }
    let n = count.unwrap_or(1);
    if let Some(missing) = (0..n).find(|k| !seen.contains_key(k)) {
        return Err(DataError::Config(format!(
            "data merge: shard {missing}/{n} is missing ({} of {n} shards given); merge needs every shard of the synthesis",
            seen.len()
        )));
    }
    let staged = crate::outdir::StagedOut::begin(out, "data merge")?;
    let target = staged.path().join("scenes");
    fs::create_dir_all(&target).map_err(|e| io_err(&target, e))?;
    for dir in shards {
        let src = dir.join("scenes");
        for e in fs::read_dir(&src).map_err(|e| io_err(&src, e))?.flatten() {
            let name = e.file_name();
            if name.to_string_lossy().starts_with('.') {
                continue;
            }
            if target.join(&name).exists() {
                return Err(format_err(&e.path(), "is in two of the shards"));
            }
            copy_dir(&e.path(), &target.join(&name))?;
        }
    }
    let rule = rule.expect("at least one shard was read");
    let labels = LabelMap::new(labels.unwrap_or_default())?;
    let manifest = finalize(staged.path(), cfg.as_ref(), &labels, rule, None, None)?;
    staged.commit()?;
    Ok(manifest)
}

fn copy_dir(src: &Path, dst: &Path) -> Result<()> {
    let stage = dst.with_file_name(format!(
        ".{}.partial-{}",
        dst.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        std::process::id()
    ));
    fn rec(src: &Path, dst: &Path) -> Result<()> {
        fs::create_dir_all(dst).map_err(|e| io_err(dst, e))?;
        for e in fs::read_dir(src).map_err(|e| io_err(src, e))?.flatten() {
            let p = e.path();
            let q = dst.join(e.file_name());
            if p.is_dir() {
                rec(&p, &q)?;
            } else {
                fs::copy(&p, &q).map_err(|e| io_err(&p, e))?;
            }
        }
        Ok(())
    }
    rec(src, &stage)?;
    fs::rename(&stage, dst).map_err(|e| io_err(dst, e))
}
