//! The closed-loop simulator (`cofl sim`): the ground-truth field drives the robot to its target
//! in an empty room without a collision, and one E1 and one E2 trial run with the shipped model.

use cofl::annotate::{AnnotateParams, LabelMap};
use cofl::data::scene::{Materials, Object, Room, RoomType, Scene, Shape, Wall};
use cofl::methods::{MethodSettings, method_by_name};
use cofl::rollout::RolloutParams;
use cofl::sim::protocol::{Protocol, ProtocolSetup, build_cases};
use cofl::sim::trial::run_trial;
use cofl::sim::{AdversarySettings, SimSettings};
use cofl::sim_job::{SceneSource, SimJob, run_sim};

/// A 6 × 4 m room with walls around it and one table.
fn empty_room() -> Scene {
    let wall = |a: [f64; 2], b: [f64; 2]| Wall {
        a,
        b,
        thickness: 0.2,
        height: 2.5,
    };
    Scene {
        id: "empty_room".into(),
        width_m: 6.4,
        height_m: 4.4,
        rooms: vec![Room {
            index: 0,
            kind: RoomType::LivingRoom,
            bounds: [0.2, 0.2, 6.2, 4.2],
        }],
        walls: vec![
            wall([0.0, 0.1], [6.4, 0.1]),
            wall([0.0, 4.3], [6.4, 4.3]),
            wall([0.1, 0.0], [0.1, 4.4]),
            wall([6.3, 0.0], [6.3, 4.4]),
        ],
        doors: Vec::new(),
        objects: vec![Object {
            label: 5,
            category: "table".into(),
            center: [4.2, 2.2],
            half: [0.5, 0.35],
            yaw: 0.0,
            height: 0.75,
            shape: Shape::Box,
            color: [150, 100, 60],
            room: 0,
            details: Vec::new(),
        }],
        materials: Materials {
            floor_colors: vec![[190, 170, 140]],
            floor_patterns: vec![0],
            wall_color: [225, 225, 220],
            texture_seed: 7,
        },
    }
}

#[test]
fn the_ground_truth_field_reaches_the_target_without_collision_in_an_empty_room() {
    let scene = empty_room();
    let labels = LabelMap::mpcat40();
    let params = AnnotateParams::default();
    let setup = ProtocolSetup {
        scene: &scene,
        room: 0,
        size: 224,
        seed: 3,
        trials: 5,
        labels: &labels,
        annotate: &params,
        adversary: AdversarySettings::default(),
    };
    let cases = build_cases(Protocol::E1, &setup).unwrap();
    assert_eq!(cases.len(), 1, "one target: the table");
    let case = &cases[0];
    assert_eq!(case.target.category, "table");
    let mut gt = method_by_name("gt", None, MethodSettings::default(), &labels).unwrap();
    let settings = SimSettings {
        replan_hz: 10.0,
        ..SimSettings::default()
    };
    for spec in &case.trials {
        let out = run_trial(gt.as_mut(), case, spec, &labels, &params, &settings, false).unwrap();
        let r = &out.record;
        assert!(
            r.on_target && !r.collided,
            "{:?}: on target {}, collided {} (final {:?}, {:.2} m from the table, {:.1} s)",
            spec.instruction,
            r.on_target,
            r.collided,
            r.final_position,
            r.final_distance_m,
            r.duration_s
        );
        assert!(r.tts_s.is_some_and(|t| t > 0.0 && t < 60.0) && r.path_length_m > 0.5);
        assert!(r.min_clearance_m > 0.0 && r.min_clearance_m.is_finite());
    }
}

#[test]
fn one_e1_and_one_e2_trial_run_with_the_shipped_model() {
    let ckpt = cofl::checkpoint::shipped_checkpoint_dir();
    let dir = std::env::temp_dir().join(format!("cofl-sim-test-{}", std::process::id()));
    for (protocol, case) in [(Protocol::E1, "C1"), (Protocol::E2, "C8")] {
        let out = dir.join(format!("{protocol:?}"));
        let job = SimJob {
            checkpoint: Some(ckpt.clone()),
            scene: SceneSource::Synth(11),
            room: None,
            protocol,
            trials: 1,
            cases: Some(vec![case.into()]),
            methods: vec!["cofl".into()],
            method_options: Default::default(),
            method_settings: MethodSettings {
                rollout: RolloutParams {
                    steps: 50,
                    ..RolloutParams::default()
                },
                ..MethodSettings::default()
            },
            // Short: replanning at 5 Hz, 20 s of simulated time.
            settings: SimSettings {
                replan_hz: 5.0,
                time_limit_s: 20.0,
                ..SimSettings::default()
            },
            size: 224,
            seed: 0,
            out: out.clone(),
            render: true,
            progress: false,
        };
        let report = run_sim(&job).unwrap();
        let results: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap())
                .unwrap();
        let cofl = &results["methods"]["cofl"];
        for key in ["on_target", "cr", "pn", "clr", "tts", "pl", "latency_ms"] {
            assert!(cofl["avg"].get(key).is_some(), "{key}");
            assert!(cofl["cases"][case].get(key).is_some(), "{key}");
        }
        assert_eq!(cofl["avg"]["trials"], 1);
        assert!(cofl["avg"]["latency_ms"].as_f64().unwrap() > 0.0);
        let table = std::fs::read_to_string(out.join("table.md")).unwrap();
        assert!(table.contains(case) && table.contains("**Avg**"), "{table}");
        assert!(out.join(format!("strip_cofl_{case}_0.png")).is_file());
        assert_eq!(report.methods["cofl"].avg.trials, 1);
    }
    std::fs::remove_dir_all(&dir).ok();
}
