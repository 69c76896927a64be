//! Fault location over a table of geometries (issue #16), through the binary: `synth` makes a
//! small fleet of each (3 healthy baseline records, 2 healthy test records, one record per
//! fault and depth 0.2 and 0.5), `diagnose` judges it. Every fault must be located and no
//! healthy record may alarm, except on the geometries of [`KNOWN_FAILURES`], which must still
//! fail exactly as recorded there, so that a fix shows up as a failing test (then move the
//! geometry out of the list).
//!
//! The longer variant (`cargo test --test geometries -- --ignored`) runs 3 seeds with two
//! records per case and prints the table the docs quote.

mod common;

use common::{diagnose_paths, epicycle, json_lines, stderr, stdout};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

struct Geometry {
    name: &'static str,
    ring: u32,
    sun: u32,
    planet: u32,
    planets: u32,
    /// `synth --window-floor`: 0 is the paper's fully windowed path.
    window_floor: f64,
    /// `synth --harmonic-gains`; `None` keeps synth's default (harmonics 1-3).
    gains: Option<&'static str>,
}

const fn g(
    name: &'static str,
    [ring, sun, planet, planets]: [u32; 4],
    window_floor: f64,
    gains: Option<&'static str>,
) -> Geometry {
    Geometry {
        name,
        ring,
        sun,
        planet,
        planets,
        window_floor,
        gains,
    }
}

/// Energy at high mesh harmonics (a structural resonance) with little at the first.
const HIGH: Option<&str> = Some("1:0.05,5:1,6:0.7,7:0.5");

/// 3 to 6 planets; Ns divisible by P (paper-sim, paper-rig, 84/21/31, 6p-30/21, 6p-36/18,
/// 5p-35/20) and not; suns smaller and larger than the planets; Na/Ns or Na/Np whole
/// (paper-rig 3/3, 84/21/31 4, 3p-40/20 2/4, 6p-36/18 2/4); weak windows (floor 0.5-0.8) and
/// energy at high harmonics.
const GEOMETRIES: [Geometry; 12] = [
    g("paper-sim 100/28/36 P4", [100, 28, 36, 4], 0.0, None),
    g("paper-rig 84/28/28 P4", [84, 28, 28, 4], 0.0, None),
    g("84/21/31 P3", [84, 21, 31, 3], 0.0, None),
    g("82/20/31 P3", [82, 20, 31, 3], 0.0, None),
    g("80/40/20 P3", [80, 40, 20, 3], 0.0, None),
    g("82/30/26 P4 weak", [82, 30, 26, 4], 0.8, None),
    g(
        "82/38/22 P5 weak high",
        [82, 38, 22, 5],
        0.8,
        Some("3:1,4:0.8,5:0.7,6:0.5,7:0.4"),
    ),
    g("68/22/23 P5 high", [68, 22, 23, 5], 0.0, HIGH),
    g("75/35/20 P5", [75, 35, 20, 5], 0.0, None),
    g("72/30/21 P6", [72, 30, 21, 6], 0.0, None),
    g("72/36/18 P6 weak", [72, 36, 18, 6], 0.5, None),
    g(
        "76/32/22 P6 high",
        [76, 32, 22, 6],
        0.0,
        Some("1:0.1,4:1,5:0.7,6:0.5"),
    ),
];

/// Geometries the method does not yet separate, with the wrong verdicts (`label -> location`)
/// measured on the CI sweep's seed, and why.
const KNOWN_FAILURES: &[(&str, &[&str], &str)] = &[
    (
        "paper-rig 84/28/28 P4",
        &["planet:moderate -> healthy", "ring:moderate -> sun"],
        "Na/Ns = Na/Np = 3: every fault frequency is a whole carrier order, no ring or sun \
         line is exclusive, and the envelope's ring and sun orders coincide",
    ),
    (
        "80/40/20 P3",
        &["ring:large -> sun", "ring:moderate -> sun"],
        "Na/Ns = 2, Na/Np = 4: no ring or sun line is exclusive, and every sun envelope order \
         is a ring order",
    ),
    (
        "82/38/22 P5 weak high",
        &["sun:large -> ring", "sun:moderate -> planet"],
        "the 0.8 window floor goes unestimated on harmonics 3-4 (templates built for a \
         fully windowed path), and the envelope's ring score rises on a sun fault",
    ),
    (
        "72/36/18 P6 weak",
        &["sun:large -> ring", "sun:moderate -> ring"],
        "the sun's envelope orders (P·Na/Ns = 12) are ring orders: the envelope's ring \
         score outvotes the sun",
    ),
];

fn synth(dir: &Path, geometry: &Geometry, seed: u64, per_case: usize) {
    let teeth = [
        geometry.ring,
        geometry.sun,
        geometry.planet,
        geometry.planets,
    ]
    .map(|n| n.to_string());
    let (window_floor, seed, per_case) = (
        geometry.window_floor.to_string(),
        seed.to_string(),
        per_case.to_string(),
    );
    let mut args = vec![
        "synth",
        "--output-dir",
        dir.to_str().unwrap(),
        "--ring",
        &teeth[0],
        "--sun",
        &teeth[1],
        "--planet",
        &teeth[2],
        "--planets",
        &teeth[3],
        "--rpm",
        "1400",
        "--samples",
        "65536",
        "--sample-rate",
        "20000",
        "--baseline-records",
        "3",
        "--healthy-records",
        "2",
        "--depths",
        "0.2,0.5",
        "--records-per-case",
        &per_case,
        "--seed",
        &seed,
        "--window-floor",
        &window_floor,
    ];
    if let Some(gains) = geometry.gains {
        args.extend(["--harmonic-gains", gains]);
    }
    let o = epicycle(&args);
    assert!(
        o.status.success(),
        "synth {}: {}",
        geometry.name,
        stderr(&o)
    );
}

/// `diagnose` rows of one geometry's fleet.
fn diagnose(dir: &Path) -> Vec<Value> {
    let o = diagnose_paths(&dir.join("fleet.h5"), &dir.join("baseline.h5"), &[]);
    assert_eq!(o.status.code(), Some(0), "diagnose: {}", stderr(&o));
    json_lines(&stdout(&o))
}

/// The wrong verdicts of one geometry's rows, sorted, as `label -> location`.
fn wrong_verdicts(rows: &[Value]) -> Vec<String> {
    let mut wrong: Vec<String> = rows
        .iter()
        .filter_map(|r| {
            let label = r["label"].as_str().unwrap();
            let location = r["location"].as_str().unwrap();
            let truth = label.split(':').next().unwrap();
            (location != truth).then(|| format!("{label} -> {location}"))
        })
        .collect();
    wrong.sort();
    wrong
}

fn sweep(seed: u64, per_case: usize) -> BTreeMap<&'static str, (usize, Vec<String>)> {
    let dir = tempfile::tempdir().unwrap();
    GEOMETRIES
        .iter()
        .map(|geometry| {
            let (na, ns, p) = (geometry.ring, geometry.sun, geometry.planets);
            assert_eq!(
                (na + ns) % p,
                0,
                "{}: planets not equally spaced",
                geometry.name
            );
            assert!(na > ns + geometry.planet, "{}", geometry.name);
            let d = dir.path().join(geometry.name.replace(['/', ' '], "_"));
            synth(&d, geometry, seed, per_case);
            let rows = diagnose(&d);
            assert_eq!(rows.len(), 2 + 6 * per_case, "{}", geometry.name);
            (geometry.name, (rows.len(), wrong_verdicts(&rows)))
        })
        .collect()
}

#[test]
fn every_geometry_locates_its_faults_or_fails_as_recorded() {
    let outcome = sweep(7, 1);
    let mut report = Vec::new();
    for (name, (_, wrong)) in &outcome {
        let known = KNOWN_FAILURES.iter().find(|(n, ..)| n == name);
        let expected: Vec<String> = known.map_or(Vec::new(), |(_, w, _)| {
            w.iter().map(|s| s.to_string()).collect()
        });
        if *wrong != expected {
            report.push(format!("{name}: wrong {wrong:?}, recorded {expected:?}"));
        }
    }
    for (name, ..) in KNOWN_FAILURES {
        assert!(outcome.contains_key(name), "{name} is not in the table");
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}

/// The on-demand table: 3 seeds, 2 records per fault and depth. Prints one line per
/// geometry (located / records, the wrong verdicts); fails where a geometry outside
/// [`KNOWN_FAILURES`] names a wrong hypothesis or raises a false alarm.
#[test]
#[ignore = "the long sweep (a few minutes): cargo test --test geometries -- --ignored"]
fn geometry_table_over_three_seeds() {
    let mut totals: BTreeMap<&str, (usize, Vec<String>)> = BTreeMap::new();
    for seed in [7, 8, 9] {
        for (name, (n, wrong)) in sweep(seed, 2) {
            let t = totals.entry(name).or_default();
            t.0 += n;
            t.1.extend(wrong);
        }
    }
    let mut unexpected = Vec::new();
    for geometry in &GEOMETRIES {
        let (n, wrong) = &totals[geometry.name];
        println!(
            "| {} | {}/{} | {} |",
            geometry.name,
            n - wrong.len(),
            n,
            wrong.join(", ")
        );
        let known = KNOWN_FAILURES.iter().any(|(k, ..)| *k == geometry.name);
        if !known && !wrong.is_empty() {
            unexpected.push(format!("{}: {wrong:?}", geometry.name));
        }
    }
    assert!(unexpected.is_empty(), "{}", unexpected.join("\n"));
}
