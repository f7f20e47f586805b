#![allow(clippy::unwrap_used)]
//! Aggregation on a small hand table and its Markdown rendering (golden string).

use std::collections::BTreeMap;

use cofl_metrics::{EpisodeMetrics, EpisodeRecord, Stats, Table};

#[allow(clippy::too_many_arguments)]
fn rec(
    dataset: &str,
    section: &str,
    method: &str,
    fge: f64,
    cr: u8,
    curv: f64,
    plr: Option<f64>,
    field: Option<(f64, f64)>,
    latency_ms: Option<f64>,
) -> EpisodeRecord {
    EpisodeRecord {
        dataset: dataset.into(),
        section: section.into(),
        method: method.into(),
        metrics: EpisodeMetrics {
            fge,
            cr,
            curv,
            plr,
            ae: field.map(|f| f.0),
            me: field.map(|f| f.1),
        },
        latency_ms,
    }
}

fn records() -> Vec<EpisodeRecord> {
    vec![
        rec(
            "MP3D",
            "A",
            "CoFL",
            0.1,
            0,
            0.1,
            Some(1.0),
            Some((10.0, 0.1)),
            Some(15.0),
        ),
        rec("MP3D", "A", "DP", 0.5, 1, 0.02, Some(1.2), None, Some(20.0)),
        rec(
            "MP3D",
            "A",
            "CoFL",
            0.3,
            1,
            0.2,
            None,
            Some((20.0, 0.2)),
            Some(17.0),
        ),
        rec("ScanNet", "A", "DP", 0.25, 0, 0.0, Some(2.0), None, None),
        rec(
            "MP3D",
            "B",
            "CoFL",
            0.4,
            0,
            0.05,
            Some(0.9),
            Some((30.0, 0.3)),
            Some(16.0),
        ),
    ]
}

fn params() -> BTreeMap<String, f64> {
    BTreeMap::from([("CoFL".to_owned(), 15.36), ("DP".to_owned(), 74.02)])
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

fn stats(s: Option<Stats>) -> (f64, Option<f64>, usize) {
    let s = s.unwrap();
    (s.mean, s.std, s.n)
}

#[test]
fn stats_of_values() {
    assert_eq!(Stats::from_values(&[]), None);
    // One value: mean = value, no sample std.
    assert_eq!(
        Stats::from_values(&[2.5]),
        Some(Stats {
            mean: 2.5,
            std: None,
            n: 1
        })
    );
    // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, Σ(x−5)² = 32, sample variance 32/7.
    let s = Stats::from_values(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
    assert!(close(s.mean, 5.0));
    assert!(close(s.std.unwrap(), (32.0f64 / 7.0).sqrt()));
    assert_eq!(s.n, 8);
}

#[test]
fn aggregation_by_hand() {
    let t = Table::from_records(&records(), &params());
    assert_eq!(t.datasets.len(), 2);
    let mp = &t.datasets[0];
    assert_eq!(mp.dataset, "MP3D");
    let names: Vec<_> = mp
        .sections
        .iter()
        .map(|s| (s.name.as_str(), s.episodes))
        .collect();
    // A: CoFL has 2 episodes, DP 1 → the header count is the larger, 2. B: 1.
    assert_eq!(names, [("A", 2), ("B", 1)]);
    let methods: Vec<_> = mp.methods.iter().map(|m| m.method.as_str()).collect();
    assert_eq!(methods, ["CoFL", "DP"]);

    let cofl = &mp.methods[0];
    assert_eq!(cofl.head_params_m, Some(15.36));
    let a = &cofl.sections[0];
    assert_eq!((a.section.as_str(), a.n), ("A", 2));
    // FGE 0.1, 0.3: mean 0.2, sample std √((0.01 + 0.01)/1) = √0.02.
    let (m, s, n) = stats(a.fge);
    assert!(close(m, 0.2) && close(s.unwrap(), 0.02f64.sqrt()) && n == 2);
    // CR 0, 1: mean 0.5, std √0.5.
    let (m, s, n) = stats(a.cr);
    assert!(close(m, 0.5) && close(s.unwrap(), 0.5f64.sqrt()) && n == 2);
    // Curv 0.1, 0.2: mean 0.15, std √0.005.
    let (m, s, _) = stats(a.curv);
    assert!(close(m, 0.15) && close(s.unwrap(), 0.005f64.sqrt()));
    // PLR 1.0 and undefined: over the one defined value.
    assert_eq!(stats(a.plr), (1.0, None, 1));
    // Field quality over all CoFL episodes of MP3D (A and B): AE 10, 20, 30 → mean 20, std 10;
    // ME 0.1, 0.2, 0.3 → mean 0.2, std 0.1; latency 15, 17, 16 → 16, std 1.
    let (m, s, n) = stats(cofl.ae);
    assert!(close(m, 20.0) && close(s.unwrap(), 10.0) && n == 3);
    let (m, s, n) = stats(cofl.me);
    assert!(close(m, 0.2) && close(s.unwrap(), 0.1) && n == 3);
    let (m, s, n) = stats(cofl.latency_ms);
    assert!(close(m, 16.0) && close(s.unwrap(), 1.0) && n == 3);

    let dp = &mp.methods[1];
    // DP has no episode in section B: n = 0 and every statistic absent.
    let b = &dp.sections[1];
    assert_eq!(
        (b.n, b.fge, b.cr, b.curv, b.plr),
        (0, None, None, None, None)
    );
    assert_eq!(dp.ae, None);
    assert_eq!(stats(dp.latency_ms), (20.0, None, 1));

    let sn = &t.datasets[1];
    assert_eq!(sn.dataset, "ScanNet");
    assert_eq!(sn.methods.len(), 1);
    assert_eq!(sn.methods[0].latency_ms, None);
}

const GOLDEN: &str = "\
**MP3D** (A: 2 episodes; B: 1 episode)

| Method | Head params (M) | A FGE↓ | A CR↓ | A Curv | A PLR | B FGE↓ | B CR↓ | B Curv | B PLR | AE↓ | ME↓ | Lat. (ms) |
| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |
| CoFL | 15.36 | 0.20 | 0.50 | 0.15 | 1.00 | 0.40 | 0.00 | 0.05 | 0.90 | 20.00° | 0.20 | 16.00 |
| DP | 74.02 | 0.50 | 1.00 | 0.02 | 1.20 | -- | -- | -- | -- | -- | -- | 20.00 |

**ScanNet** (A: 1 episode)

| Method | Head params (M) | A FGE↓ | A CR↓ | A Curv | A PLR | AE↓ | ME↓ | Lat. (ms) |
| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |
| DP | 74.02 | 0.25 | 0.00 | 0.00 | 2.00 | -- | -- | -- |
";

#[test]
fn markdown_golden() {
    let t = Table::from_records(&records(), &params());
    assert_eq!(t.to_markdown(), GOLDEN);
    // No head-parameter counts → `--`; a `|` in a name is escaped.
    let mut r = records();
    r[0].method = "Co|FL".into();
    let md = Table::from_records(&r[..1], &BTreeMap::new()).to_markdown();
    assert!(md.contains("| Co\\|FL | -- | 0.10 |"), "{md}");
    assert_eq!(Table::from_records(&[], &params()).to_markdown(), "");
}

#[test]
fn json_has_the_same_content() {
    let t = Table::from_records(&records(), &params());
    let json = t.to_json().unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let cofl = &v["datasets"][0]["methods"][0];
    assert_eq!(cofl["method"], "CoFL");
    assert_eq!(cofl["head_params_m"], 15.36);
    assert_eq!(cofl["sections"][0]["plr"]["n"], 1);
    assert!(cofl["sections"][0]["plr"]["std"].is_null());
    assert!(v["datasets"][0]["methods"][1]["sections"][1]["fge"].is_null());
    assert_eq!(v["datasets"][0]["sections"][0]["episodes"], 2);
    // Round trip (serde_json's default parser may be one ulp off on some floats, so compare
    // the rendered table rather than the raw floats).
    let back: Table = serde_json::from_str(&json).unwrap();
    assert_eq!(back.to_markdown(), t.to_markdown());
    assert_eq!(back.datasets[0].methods[0].ae, t.datasets[0].methods[0].ae);
}

#[test]
fn records_round_trip_through_json() {
    let r = records();
    let json = serde_json::to_string(&r).unwrap();
    let back: Vec<EpisodeRecord> = serde_json::from_str(&json).unwrap();
    assert_eq!(back, r);
    // latency_ms may be omitted.
    let one: EpisodeRecord = serde_json::from_str(
        r#"{"dataset":"D","section":"A","method":"M","metrics":{"fge":0.1,"cr":0,"curv":0.0,"plr":null}}"#,
    )
    .unwrap();
    assert_eq!(
        (one.latency_ms, one.metrics.plr, one.metrics.ae),
        (None, None, None)
    );
}
