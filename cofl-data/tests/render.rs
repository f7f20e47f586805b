#![allow(clippy::unwrap_used)]
//! Tests of the BEV renderer: calibration, occlusion, semantics, determinism, difficulty, speed,
//! and a demo picture at `render_demo.png` in the test's temp dir (`CARGO_TARGET_TMPDIR`).

use std::time::Instant;

use cofl_annotate::LabelMap;
use cofl_data::render::{
    HeightField, HeightFieldConfig, RenderConfig, ViewKind, colorize_semantic, look_at_region,
    render_region_views, render_view,
};
use cofl_data::scene::{Detail, Door, Materials, Object, Room, RoomType, Scene, Shape, Wall};
use image::RgbImage;

const TALL: u16 = 7; // cabinet
const LOW: u16 = 5; // table

#[allow(clippy::too_many_arguments)]
fn obj(
    label: u16,
    category: &str,
    center: [f64; 2],
    half: [f64; 2],
    yaw: f64,
    height: f64,
    shape: Shape,
    color: [u8; 3],
    room: usize,
) -> Object {
    Object {
        label,
        category: category.to_string(),
        center,
        half,
        yaw,
        height,
        shape,
        color,
        room,
        details: Vec::new(),
    }
}

fn wall(a: [f64; 2], b: [f64; 2]) -> Wall {
    Wall {
        a,
        b,
        thickness: 0.15,
        height: 2.5,
    }
}

/// Two rooms side by side (a living room 0–4 m and a bedroom 4.15–8 m, both 6 m deep) with a
/// doorway between them; a tall cabinet stands just south of a low table in the living room.
fn scene() -> Scene {
    let t = 0.075;
    let rooms = vec![
        Room {
            index: 0,
            kind: RoomType::LivingRoom,
            bounds: [0.0 + t, 0.0 + t, 4.0, 6.0 - t],
        },
        Room {
            index: 1,
            kind: RoomType::Bedroom,
            bounds: [4.15, 0.0 + t, 8.0 - t, 6.0 - t],
        },
    ];
    let walls = vec![
        wall([0.0, 0.0], [8.0, 0.0]),
        wall([8.0, 0.0], [8.0, 6.0]),
        wall([8.0, 6.0], [0.0, 6.0]),
        wall([0.0, 6.0], [0.0, 0.0]),
        // Inner wall at x = 4.075 with a doorway y ∈ [2.6, 3.5].
        wall([4.075, 0.0], [4.075, 2.6]),
        wall([4.075, 3.5], [4.075, 6.0]),
    ];
    let doors = vec![Door {
        center: [4.075, 3.05],
        width: 0.9,
        vertical: true,
    }];
    let mut bed = obj(
        11,
        "bed",
        [6.6, 1.3],
        [1.0, 0.8],
        0.0,
        0.55,
        Shape::Box,
        [200, 190, 205],
        1,
    );
    bed.details = vec![
        Detail {
            center: [0.75, -0.4],
            half: [0.17, 0.3],
            shape: Shape::Box,
            color: [245, 245, 240],
            height: 0.1,
        },
        Detail {
            center: [0.75, 0.4],
            half: [0.17, 0.3],
            shape: Shape::Box,
            color: [245, 245, 240],
            height: 0.1,
        },
        Detail {
            center: [-0.3, 0.0],
            half: [0.65, 0.78],
            shape: Shape::Box,
            color: [120, 150, 190],
            height: 0.03,
        },
    ];
    let mut sofa = obj(
        10,
        "sofa",
        [0.75, 4.2],
        [0.45, 1.0],
        0.0,
        0.45,
        Shape::Box,
        [90, 110, 140],
        0,
    );
    sofa.details = vec![Detail {
        center: [-0.33, 0.0],
        half: [0.12, 1.0],
        shape: Shape::Box,
        color: [80, 100, 130],
        height: 0.4,
    }];
    let objects = vec![
        // The occlusion pair: the tall cabinet south of (in front of, for a north-looking
        // camera) the low table.
        obj(
            TALL,
            "cabinet",
            [2.0, 3.2],
            [0.45, 0.25],
            0.0,
            1.9,
            Shape::Box,
            [150, 100, 60],
            0,
        ),
        obj(
            LOW,
            "table",
            [2.0, 2.25],
            [0.5, 0.35],
            0.0,
            0.45,
            Shape::Box,
            [180, 140, 90],
            0,
        ),
        sofa,
        obj(
            14,
            "plant",
            [3.6, 0.45],
            [0.25, 0.25],
            0.0,
            1.1,
            Shape::Ellipse,
            [60, 130, 50],
            0,
        ),
        obj(
            3,
            "chair",
            [1.0, 1.0],
            [0.22, 0.22],
            0.5,
            0.9,
            Shape::Box,
            [120, 80, 50],
            0,
        ),
        obj(
            22,
            "tv_monitor",
            [3.8, 4.2],
            [0.05, 0.6],
            0.0,
            1.2,
            Shape::Box,
            [30, 30, 35],
            0,
        ),
        bed,
        obj(
            13,
            "chest_of_drawers",
            [7.55, 4.8],
            [0.3, 0.5],
            0.0,
            0.9,
            Shape::Box,
            [110, 75, 45],
            1,
        ),
        obj(
            5,
            "table",
            [5.6, 4.5],
            [0.4, 0.4],
            0.0,
            0.75,
            Shape::Ellipse,
            [170, 120, 70],
            1,
        ),
        obj(
            39,
            "objects",
            [5.0, 2.6],
            [0.2, 0.15],
            0.7,
            0.3,
            Shape::Box,
            [200, 60, 60],
            1,
        ),
    ];
    Scene {
        id: "scene_test".to_string(),
        width_m: 8.0,
        height_m: 6.0,
        rooms,
        walls,
        doors,
        objects,
        materials: Materials {
            floor_colors: vec![[170, 130, 90], [150, 140, 130]],
            floor_patterns: vec![0, 2],
            wall_color: [225, 220, 210],
            texture_seed: 12345,
        },
    }
}

fn field(s: &Scene) -> HeightField {
    HeightField::build(s, &HeightFieldConfig::default())
}

const LIVING: [f64; 4] = [0.0, 0.0, 4.15, 6.0];

#[test]
fn homography_matches_projection() {
    for (pitch, yaw) in [
        (90.0, 0.0),
        (45.0, 0.0),
        (60.0, 33.0),
        (80.0, 250.0),
        (52.0, 181.0),
    ] {
        let cam = look_at_region(LIVING, pitch, yaw, 224, 50.0);
        let p = cam.projection_matrix();
        for &(x, y) in &[(0.0, 0.0), (4.15, 6.0), (1.3, 2.7), (3.9, 0.2), (-1.0, 7.5)] {
            let h = cam.project_floor(x, y).unwrap();
            let q = cam.project([x, y, 0.0]).unwrap();
            let w: Vec<f64> = (0..3)
                .map(|i| p[i][0] * x + p[i][1] * y + p[i][3])
                .collect();
            let r = [w[0] / w[2], w[1] / w[2]];
            for k in 0..2 {
                assert!((h[k] - q[k]).abs() < 1e-8, "{pitch} {yaw}: {h:?} vs {q:?}");
                assert!((h[k] - r[k]).abs() < 1e-8);
            }
            // The inverse: the floor point under the pixel.
            let f = cam.floor_point(h[0], h[1]).unwrap();
            assert!((f[0] - x).abs() < 1e-6 && (f[1] - y).abs() < 1e-6, "{f:?}");
        }
        // R is orthogonal, det −1 (left-handed world, right-handed camera).
        let r = cam.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let d: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                assert!((d - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        assert!((det + 1.0).abs() < 1e-12);
        // The camera is where t says, and it frames the region: all corners inside, and the
        // region is not tiny.
        let c = cam.to_camera(cam.position);
        assert!(c.iter().all(|v| v.abs() < 1e-9));
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in &[(0.0, 0.0), (4.15, 0.0), (4.15, 6.0), (0.0, 6.0)] {
            let [u, v] = cam.project_floor(x, y).unwrap();
            assert!(
                (0.0..=224.0).contains(&u) && (0.0..=224.0).contains(&v),
                "{u} {v}"
            );
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
        }
        assert!(
            (u1 - u0).max(v1 - v0) > 200.0,
            "{pitch} {yaw}: {u0} {u1} {v0} {v1}"
        );
        assert!(((u0 + u1) / 2.0 - 112.0).abs() < 1.0 && ((v0 + v1) / 2.0 - 112.0).abs() < 1.0);
    }
    // Top-down at yaw 0: image axes are world axes (north up).
    let cam = look_at_region(LIVING, 90.0, 0.0, 224, 30.0);
    let a = cam.project_floor(1.0, 1.0).unwrap();
    let b = cam.project_floor(2.0, 1.5).unwrap();
    assert!(b[0] > a[0] && b[1] > a[1]);
    assert!(((b[0] - a[0]) - 2.0 * (b[1] - a[1])).abs() < 1e-6);
    // Yaw 90°: looking east, so north is to the left.
    let cam = look_at_region(LIVING, 60.0, 90.0, 224, 50.0);
    let n = cam.project_floor(2.0, 2.0).unwrap();
    let s = cam.project_floor(2.0, 4.0).unwrap();
    assert!(n[0] < s[0]);
    // Serde round trip.
    let js = serde_json::to_string(&cam).unwrap();
    let back: cofl_data::render::Camera = serde_json::from_str(&js).unwrap();
    assert_eq!(back, cam);
}

#[test]
fn tall_box_occludes_low_box() {
    let s = scene();
    let hf = field(&s);
    let cfg = RenderConfig::default();
    // Looking north at 45°: the cabinet (south) stands in front of the table (north).
    let cam = look_at_region(LIVING, 45.0, 0.0, 224, 50.0);
    let view = render_view(&s, &hf, &cam, &cfg, 1);
    let top = render_view(
        &s,
        &hf,
        &look_at_region(LIVING, 90.0, 0.0, 224, 30.0),
        &cfg,
        1,
    );
    // The table's top: visible in the top-down view, hidden behind the cabinet obliquely.
    let mut hidden = 0;
    let mut total = 0;
    for &(x, y) in &[(2.0, 2.3), (1.8, 2.4), (2.2, 2.45), (2.0, 2.55)] {
        let [u, v] = top.camera.project([x, y, 0.45]).unwrap();
        assert_eq!(top.semantic[[v as usize, u as usize]], LOW);
        let [u, v] = cam.project([x, y, 0.45]).unwrap();
        total += 1;
        if view.semantic[[v as usize, u as usize]] == TALL {
            hidden += 1;
        }
    }
    assert!(
        hidden >= 3,
        "{hidden} of {total} table points hidden by the cabinet"
    );
    // Seen from the north (yaw 180°), the table is in front and visible.
    let cam = look_at_region(LIVING, 45.0, 180.0, 224, 50.0);
    let back = render_view(&s, &hf, &cam, &cfg, 1);
    let [u, v] = cam.project([2.0, 2.2, 0.45]).unwrap();
    assert_eq!(back.semantic[[v as usize, u as usize]], LOW);
    // Cabinet pixels in the oblique view outnumber its top-down footprint (its side is seen).
    let count =
        |v: &cofl_data::render::View, l: u16| v.semantic.iter().filter(|&&x| x == l).count();
    assert!(count(&view, TALL) > count(&top, TALL));
}

/// Fraction of pixels of a top-down view whose label is the height field's label at the floor
/// point under the pixel (the height field resampled through the inverse homography).
fn top_down_agreement(s: &Scene, hf: &HeightField, bounds: [f64; 4], fov: f64) -> f64 {
    let cfg = RenderConfig::default();
    let cam = look_at_region(bounds, 90.0, 0.0, 224, fov);
    let view = render_view(s, hf, &cam, &cfg, 3);
    assert_eq!(view.kind, ViewKind::TopDown);
    let mut same = 0usize;
    for v in 0..224 {
        for u in 0..224 {
            let [x, y] = cam.floor_point(u as f64 + 0.5, v as f64 + 0.5).unwrap();
            if view.semantic[[v, u]] == hf.label_at(x, y) {
                same += 1;
            }
        }
    }
    same as f64 / (224.0 * 224.0)
}

#[test]
fn top_down_semantic_matches_height_field() {
    let s = scene();
    let hf = field(&s);
    // A flat copy of the scene (everything 2 cm tall): no parallax, so the top-down semantic is
    // the height field resampled up to the cells cut by pixel borders.
    let mut flat = s.clone();
    for o in &mut flat.objects {
        o.height = 0.02;
        for d in &mut o.details {
            d.height = 0.0;
        }
    }
    let flat_hf = HeightField::build(
        &flat,
        &HeightFieldConfig {
            wall_cut_height: 0.02,
            ..HeightFieldConfig::default()
        },
    );
    let fov = RenderConfig::default().topdown_fov_deg;
    for bounds in [
        LIVING,
        [4.0, 0.0, 8.0, 6.0],
        [0.0, 0.0, 8.0, 6.0],
        [1.0, 1.5, 3.0, 3.0],
    ] {
        let f = top_down_agreement(&flat, &flat_hf, bounds, fov);
        let d = top_down_agreement(&s, &hf, bounds, fov);
        let n = top_down_agreement(&s, &hf, bounds, 10.0);
        println!("{bounds:?}: flat {f:.4}, default fov {d:.4}, 10° fov {n:.4}");
        assert!(f > 0.99, "{bounds:?}: {f}");
        // With real heights, the perspective camera sees the tops of walls and furniture a few
        // pixels off their footprints (leaning away from the image centre).
        assert!(d > 0.9, "{bounds:?}: {d}");
        assert!(n > 0.95, "{bounds:?}: {n}");
    }
}

#[test]
fn deterministic_and_valid() {
    let s = scene();
    let hf = field(&s);
    let hf2 = field(&s);
    assert_eq!(hf.labels(), hf2.labels());
    assert_eq!(hf.albedo(), hf2.albedo());
    let cfg = RenderConfig::default();
    let a = render_region_views(&s, &hf, LIVING, &cfg, 42);
    let b = render_region_views(&s, &hf2, LIVING, &cfg, 42);
    let c = render_region_views(&s, &hf, LIVING, &cfg, 43);
    assert_eq!(a.len(), 9);
    let map = LabelMap::mpcat40();
    for (i, (va, vb)) in a.iter().zip(&b).enumerate() {
        assert_eq!(va.index, i);
        assert_eq!(
            va.kind,
            if i == 0 {
                ViewKind::TopDown
            } else {
                ViewKind::Oblique
            }
        );
        assert_eq!(va.region, LIVING);
        assert_eq!(va.rgb.as_raw(), vb.rgb.as_raw());
        assert_eq!(va.semantic, vb.semantic);
        assert_eq!(va.camera, vb.camera);
        assert_eq!(va.rgb.dimensions(), (224, 224));
        assert_eq!(va.semantic.dim(), (224, 224));
        map.check_map(&va.semantic.view()).unwrap();
        for &l in va.semantic.iter() {
            assert!(map.get(l as u32).is_some(), "label {l}");
        }
        if i > 0 {
            let p = va.camera.pitch_deg;
            assert!((45.0..80.0).contains(&p), "{p}");
            assert!((0.0..360.0).contains(&va.camera.yaw_deg));
        } else {
            assert_eq!(va.camera.pitch_deg, 90.0);
        }
        // The scene is mostly visible: floor and objects fill most of the frame.
        let void = va.semantic.iter().filter(|&&l| l == 0).count();
        assert!(void < 224 * 224 / 2, "view {i}: {void} void pixels");
    }
    assert_ne!(a[1].rgb.as_raw(), c[1].rgb.as_raw());
    assert_ne!(a[1].camera, c[1].camera);
}

/// Mean absolute Laplacian: a measure of high-frequency content (noise).
fn roughness(img: &RgbImage) -> f64 {
    let (w, h) = img.dimensions();
    let mut s = 0.0;
    let mut n = 0.0;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            for k in 0..3 {
                let p = |dx: i32, dy: i32| {
                    img.get_pixel((x as i32 + dx) as u32, (y as i32 + dy) as u32)[k] as f64
                };
                s += (4.0 * p(0, 0) - p(1, 0) - p(-1, 0) - p(0, 1) - p(0, -1)).abs();
                n += 1.0;
            }
        }
    }
    s / n
}

#[test]
fn difficulty_changes_noise() {
    let s = scene();
    let hf = field(&s);
    let cam = look_at_region(LIVING, 60.0, 20.0, 224, 50.0);
    let easy = RenderConfig {
        difficulty: 0.0,
        ..RenderConfig::default()
    };
    let hard = RenderConfig {
        difficulty: 1.0,
        ..RenderConfig::default()
    };
    let (mut re, mut rh) = (0.0, 0.0);
    for seed in 0..4 {
        let e = render_view(&s, &hf, &cam, &easy, seed);
        let h = render_view(&s, &hf, &cam, &hard, seed);
        // Geometry and semantics do not depend on the difficulty.
        assert_eq!(e.semantic, h.semantic);
        re += roughness(&e.rgb);
        rh += roughness(&h.rgb);
    }
    println!(
        "roughness: difficulty 0 → {:.2}, difficulty 1 → {:.2}",
        re / 4.0,
        rh / 4.0
    );
    assert!(rh > 1.5 * re, "{re} vs {rh}");
}

#[test]
fn timing() {
    let s = scene();
    let t0 = Instant::now();
    let hf = field(&s);
    let build = t0.elapsed();
    let cfg = RenderConfig::default();
    // Warm up once.
    let _ = render_region_views(&s, &hf, LIVING, &cfg, 0);
    let t1 = Instant::now();
    let mut n = 0;
    for seed in 0..4 {
        for bounds in [LIVING, [4.0, 0.0, 8.0, 6.0]] {
            n += render_region_views(&s, &hf, bounds, &cfg, seed).len();
        }
    }
    let per_view = t1.elapsed().as_secs_f64() * 1e3 / n as f64;
    let no_shadow = RenderConfig {
        shadows: false,
        ..cfg.clone()
    };
    let t2 = Instant::now();
    let m = render_region_views(&s, &hf, LIVING, &no_shadow, 0).len();
    let per_view_ns = t2.elapsed().as_secs_f64() * 1e3 / m as f64;
    let (r, c) = hf.dim();
    println!(
        "height field {r}×{c}: {:.1} ms; {n} views: {per_view:.2} ms per 224² view \
         ({per_view_ns:.2} ms without shadows)",
        build.as_secs_f64() * 1e3
    );
}

#[test]
fn demo_picture() {
    let s = scene();
    let hf = field(&s);
    let cfg = RenderConfig::default();
    let views = render_region_views(&s, &hf, LIVING, &cfg, 7);
    let size = cfg.size;
    let cols = 3u32;
    let rows = (views.len() as u32).div_ceil(cols);
    let mut out = RgbImage::new(cols * size, rows * 2 * size);
    for (i, v) in views.iter().enumerate() {
        let (cx, cy) = ((i as u32 % cols) * size, (i as u32 / cols) * 2 * size);
        let sem = colorize_semantic(&v.semantic);
        for y in 0..size {
            for x in 0..size {
                out.put_pixel(cx + x, cy + y, *v.rgb.get_pixel(x, y));
                out.put_pixel(cx + x, cy + size + y, *sem.get_pixel(x, y));
            }
        }
    }
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("render_demo.png");
    out.save(&path).unwrap();
    println!("wrote {}", path.display());
}

#[test]
fn degenerate_inputs_do_not_panic() {
    // An empty scene: everything is void.
    let mut empty = scene();
    empty.rooms.clear();
    empty.walls.clear();
    empty.doors.clear();
    empty.objects.clear();
    let hf = field(&empty);
    let cfg = RenderConfig::default();
    for v in render_region_views(&empty, &hf, LIVING, &cfg, 5) {
        assert!(v.semantic.iter().all(|&l| l == 0));
    }
    // A region far outside the scene, a tiny image, a degenerate region.
    let s = scene();
    let hf = field(&s);
    let tiny = RenderConfig {
        size: 1,
        oblique_views: 2,
        ..RenderConfig::default()
    };
    assert_eq!(
        render_region_views(&s, &hf, [50.0, 50.0, 52.0, 52.0], &cfg, 1).len(),
        9
    );
    assert_eq!(render_region_views(&s, &hf, LIVING, &tiny, 1).len(), 3);
    let v = render_view(
        &s,
        &hf,
        &look_at_region([2.0, 2.0, 2.0, 2.0], 60.0, 10.0, 32, 50.0),
        &cfg,
        0,
    );
    assert_eq!(v.semantic.dim(), (32, 32));
    // A coarse height field still renders.
    let coarse = HeightField::build(
        &s,
        &HeightFieldConfig {
            px_per_m: 7.0,
            ..HeightFieldConfig::default()
        },
    );
    let v = render_region_views(&s, &coarse, LIVING, &cfg, 2);
    assert!(v[0].semantic.iter().any(|&l| l == TALL));
}
