//! Fault location over a table of geometries (issue #16), through the binary: `synth` makes a
//! small fleet of each (3 healthy baseline records, 2 healthy test records, one record per
//! fault and depth 0.2 and 0.5), `diagnose` judges it. Every fault must be located and no
//! healthy record may alarm, except on the geometries of [`KNOWN_FAILURES`], which must still
//! fail exactly as recorded there, so that a fix shows up as a failing test (then move the
//! geometry out of the list). On a geometry whose ring or sun has no exclusive comb line
//! ([`SHARED_ONLY`]), or where a hypothesis keeps too few lines to be judged ([`THIN_COMBS`]),
//! a fault reported between two hypotheses that include the truth ("ring or sun") is the
//! honest answer, not a failure; anywhere else it is wrong.
//!
//! The longer variant (`cargo test --test geometries -- --ignored`) runs 3 seeds with two
//! records per case and prints the table the docs quote.

use crate::common;

use common::{diagnose_paths, epicycle, json_lines, stderr, stdout};
use serde_json::{json, Value};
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
/// measured on the CI sweep's seed (none where only the long sweep's seeds fail), and why.
/// None since `indicator::name_many_lines_raised`: the paper's rig missed 1 of 42 moderate
/// planet faults on the long sweep, under the planet's learnt alarm (ring faults are located
/// by the magnitude-pattern fit: Na/Ns = Na/Np = 3 leaves neither an exclusive line).
const KNOWN_FAILURES: &[(&str, &[&str], &str)] = &[];

fn synth(dir: &Path, geometry: &Geometry, seed: u64, per_case: usize, healthy: usize) {
    let teeth = [
        geometry.ring,
        geometry.sun,
        geometry.planet,
        geometry.planets,
    ]
    .map(|n| n.to_string());
    let (window_floor, seed, per_case, healthy) = (
        geometry.window_floor.to_string(),
        seed.to_string(),
        per_case.to_string(),
        healthy.to_string(),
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
        &healthy,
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
/// A synthetic fleet of the named geometry in a fresh temporary folder.
fn synthesized(
    name: &str,
    seed: u64,
    per_case: usize,
    healthy: usize,
) -> (&'static Geometry, tempfile::TempDir) {
    let geometry = GEOMETRIES.iter().find(|g| g.name == name).unwrap();
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path(), geometry, seed, per_case, healthy);
    (geometry, dir)
}

/// A synthesized fleet's rows, after checking that no fault got a wrong name.
fn rows_without_wrong_names(name: &str, seed: u64, per_case: usize, healthy: usize) -> Vec<Value> {
    let (geometry, dir) = synthesized(name, seed, per_case, healthy);
    let rows = diagnose(dir.path());
    let v = verdicts(geometry.name, &rows);
    assert!(v.wrong.is_empty(), "{name}, seed {seed}: {:?}", v.wrong);
    rows
}

/// The rows of `hypothesis`'s faults, after checking there are `count` and each is named so.
fn faults_all_named<'a>(rows: &'a [Value], hypothesis: &str, count: usize) -> Vec<&'a Value> {
    let prefix = format!("{hypothesis}:");
    let faults: Vec<&Value> = rows
        .iter()
        .filter(|r| r["label"].as_str().unwrap().starts_with(&prefix))
        .collect();
    assert_eq!(faults.len(), count, "{faults:?}");
    assert!(
        faults.iter().all(|r| r["location"] == hypothesis),
        "{faults:?}"
    );
    faults
}

fn diagnose(dir: &Path) -> Vec<Value> {
    let o = diagnose_paths(&dir.join("fleet.h5"), &dir.join("baseline.h5"), &[]);
    assert_eq!(o.status.code(), Some(0), "diagnose: {}", stderr(&o));
    json_lines(&stdout(&o))
}

/// Geometries where some hypotheses have no exclusive comb line (the plan warns), so a fault
/// may be reported between two of them ("ring or sun"); anywhere else such a verdict is wrong.
const SHARED_ONLY: &[&str] = &["paper-rig 84/28/28 P4", "80/40/20 P3", "72/36/18 P6 weak"];

/// Geometries where a hypothesis keeps too few lines above the floor at the usable harmonics
/// for its score to reach its alarm, so a name may be set beside it
/// (`indicator::place_beside_unjudged`): a pair naming the truth is honest there too.
const THIN_COMBS: &[&str] = &["82/38/22 P5 weak high"];

fn pairs_allowed(name: &str) -> bool {
    SHARED_ONLY.contains(&name) || THIN_COMBS.contains(&name)
}

/// One geometry's verdicts: the rows, the honest ambiguities (`label -> "a or b"` naming
/// the truth, where [`pairs_allowed`]) and the wrong verdicts, each sorted, as
/// `label -> location`.
#[derive(Default)]
struct Verdicts {
    rows: usize,
    ambiguous: Vec<String>,
    wrong: Vec<String>,
}

fn verdicts(name: &str, rows: &[Value]) -> Verdicts {
    let mut v = Verdicts {
        rows: rows.len(),
        ..Verdicts::default()
    };
    for r in rows {
        let label = r["label"].as_str().unwrap();
        let location = r["location"].as_str().unwrap();
        let truth = label.split(':').next().unwrap();
        let named: Vec<&str> = location.split(" or ").collect();
        let line = format!("{label} -> {location}");
        if location == truth {
            continue;
        } else if named.len() == 2 && named.contains(&truth) && pairs_allowed(name) {
            v.ambiguous.push(line);
        } else {
            v.wrong.push(line);
        }
    }
    v.ambiguous.sort();
    v.wrong.sort();
    v
}

fn sweep(seed: u64, per_case: usize) -> BTreeMap<&'static str, Verdicts> {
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
            synth(&d, geometry, seed, per_case, 2);
            let rows = diagnose(&d);
            assert_eq!(rows.len(), 2 + 6 * per_case, "{}", geometry.name);
            (geometry.name, verdicts(geometry.name, &rows))
        })
        .collect()
}

#[test]
fn every_geometry_locates_its_faults_or_fails_as_recorded() {
    let outcome = sweep(7, 1);
    let mut report = Vec::new();
    for (name, v) in &outcome {
        let known = KNOWN_FAILURES.iter().find(|(n, ..)| n == name);
        let expected: Vec<String> = known.map_or(Vec::new(), |(_, w, _)| {
            w.iter().map(|s| s.to_string()).collect()
        });
        if v.wrong != expected {
            report.push(format!(
                "{name}: wrong {:?}, recorded {expected:?}",
                v.wrong
            ));
        }
        // No healthy record is ever placed between two hypotheses.
        assert!(
            v.ambiguous.iter().all(|a| !a.starts_with("healthy")),
            "{name}: {:?}",
            v.ambiguous
        );
    }
    for (name, ..) in KNOWN_FAILURES {
        assert!(outcome.contains_key(name), "{name} is not in the table");
    }
    // The paper's rig: no ring or sun line is exclusive, yet the magnitude-pattern fit
    // locates its ring faults (as the paper did), not "ring or sun".
    let rig = &outcome["paper-rig 84/28/28 P4"];
    let ring_faults = |v: &[String]| v.iter().filter(|a| a.starts_with("ring:")).count();
    assert_eq!(
        (ring_faults(&rig.ambiguous), ring_faults(&rig.wrong)),
        (0, 0),
        "{:?} {:?}",
        rig.ambiguous,
        rig.wrong
    );
    assert!(report.is_empty(), "{}", report.join("\n"));
}

/// 82/30/26 P4 on seed 11, on the 2nd harmonic alone (and the true window floor, 0.8): the
/// odd harmonics' mesh lines cancel among the 4 planets, and until 2026-12-19 the harmonic
/// choice, measuring them by that cancelled line, kept only the 2nd. The sun then has 2 comb
/// lines and 2 envelope orders. Its faults move both by ten times their alarms; each witness
/// alone is too thin to alarm, and together they name the sun (`indicator::name_corroborated`).
/// The choice itself now measures the odd harmonics by their sidebands and keeps 1-3.
#[test]
fn a_sun_both_witnesses_see_on_too_few_lines_is_named() {
    let (_, dir) = synthesized("82/30/26 P4 weak", 11, 1, 2);
    let (fleet, baseline) = (dir.path().join("fleet.h5"), dir.path().join("baseline.h5"));
    let gearbox = dir.path().join("gearbox.toml");
    std::fs::write(
        &gearbox,
        "[gearbox]\nring_teeth = 82\nsun_teeth = 30\nplanet_teeth = 26\nplanets = 4\n\
         [model.window]\nshape = { shape = \"hann\" }\nwidth_deg = 90.0\nfloor = 0.8\n",
    )
    .unwrap();
    let only_the_second = ["--harmonics", "2", "--gearbox", gearbox.to_str().unwrap()];
    for (args, expected) in [
        (&only_the_second[..], json!([2])),
        (&["--harmonics", "auto"][..], json!([1, 2, 3])),
    ] {
        let harmonics = args[1];
        let o = diagnose_paths(&fleet, &baseline, args);
        assert_eq!(o.status.code(), Some(0), "diagnose: {}", stderr(&o));
        let rows = json_lines(&stdout(&o));
        assert_eq!(rows.len(), 8);
        for r in &rows {
            assert_eq!(r["harmonics"], expected, "{r}");
            let label = r["label"].as_str().unwrap();
            let truth = label.split(':').next().unwrap();
            assert_eq!(r["location"].as_str().unwrap(), truth, "{label}: {r}");
            if truth == "sun" && harmonics == "2" {
                assert!(r["lines"]["sun"]["exclusive"].as_u64().unwrap() < 3, "{r}");
                assert_eq!(r["evidence"], "both", "{r}");
            }
        }
    }
}

/// 84/21/31 P3 (Ns divisible by P): every sun envelope order lies on the ring's, and a
/// moderate sun fault raises the ring's exclusive envelope orders to twice their alarm. Its
/// ALR, on about 40 lines, stood just under the sun's alarm as learnt from healthy scores on
/// far fewer lines, so the envelope decided alone and named the ring, on every seed from 10
/// to 14. The alarm now shrinks for a score on more lines than the healthy ones
/// (`Alarms::for_lines`), and the ALR names the sun.
#[test]
fn a_sun_fault_the_envelope_reads_on_the_ring_orders_is_named_sun() {
    let (_, dir) = synthesized("84/21/31 P3", 10, 1, 2);
    let rows = diagnose(dir.path());
    assert_eq!(rows.len(), 8);
    let f = |v: &Value| v.as_f64().unwrap();
    for r in &rows {
        let label = r["label"].as_str().unwrap();
        let truth = label.split(':').next().unwrap();
        assert_eq!(r["location"].as_str().unwrap(), truth, "{label}: {r}");
        if label == "sun:moderate" {
            // The trap is there: the ring's envelope alarms, its comb lines are unchanged.
            assert!(
                f(&r["envelope"]["ring"]) > f(&r["envelope_alarm"]["ring"]),
                "{r}"
            );
            assert!(f(&r["alr"]["ring"]) < 0.5 * f(&r["alarm"]["ring"]), "{r}");
            assert!(
                r["lines"]["sun"]["exclusive"].as_u64().unwrap() >= 30,
                "{r}"
            );
            assert!(f(&r["score"]["sun"]) > f(&r["alarm"]["sun"]), "{r}");
        }
    }
}

/// 72/36/18 P6 behind a half window (seed 8): no hypothesis has an exclusive comb line, and a
/// moderate sun fault moves only the sun's 3 envelope orders, to 5 times its alarm. The
/// healthy records never assessed the sun, so its alarm asks for twice the usual 2 orders, and
/// both moderate sun faults read healthy. A strong score there now counts on the usual
/// minimum when it is the only one (`indicator::name_strong_silent`).
#[test]
fn a_sun_fault_seen_strongly_on_a_few_envelope_orders_is_found() {
    let (geometry, dir) = synthesized("72/36/18 P6 weak", 8, 2, 2);
    let rows = diagnose(dir.path());
    let v = verdicts(geometry.name, &rows);
    assert!(v.wrong.is_empty(), "{:?}", v.wrong);
    let found: Vec<&Value> = rows
        .iter()
        .filter(|r| r["label"] == "sun:moderate" && r["evidence"] == "envelope")
        .collect();
    assert_eq!(found.len(), 2, "{rows:?}");
    for r in found {
        let f = |v: &Value| v.as_f64().unwrap();
        assert!(r["envelope_lines"]["sun"].as_u64().unwrap() < 4, "{r}");
        assert!(
            f(&r["envelope"]["sun"]) >= 3.0 * f(&r["envelope_alarm"]["sun"]),
            "{r}"
        );
    }
}

/// 72/36/18 P6 behind a half window (seed 10, 4 records a case): no hypothesis has an
/// exclusive comb line, and the sun's envelope orders (12k) all lie on the ring's (6k), so
/// the sun's envelope score is its orders' change less the ring's own. Large ring faults move
/// the ring's own orders to 2-3.5 times their alarm and leave the sun's net score at 0, yet
/// the comb's shared lines alone fit the sun as well or better, and one was named sun, others
/// "ring or sun". The envelope now rules out such a sun (`indicator::ruled_out_by_envelope`):
/// the large ring faults are named ring, and no fault gets a wrong name.
#[test]
fn large_ring_faults_whose_own_envelope_orders_moved_are_not_named_sun() {
    let rows = rows_without_wrong_names("72/36/18 P6 weak", 10, 4, 2);
    let large: Vec<&Value> = rows.iter().filter(|r| r["label"] == "ring:large").collect();
    assert_eq!(large.len(), 4);
    for r in large {
        assert_eq!(r["location"], "ring", "{r}");
        assert_eq!(r["envelope"]["sun"].as_f64(), Some(0.0), "{r}");
    }
}

/// 80/40/20 P3 on seed 10 (4 records a case): every fault frequency is a whole carrier order,
/// and no ring or sun comb line is exclusive. A large ring fault read "sun or planet" from the
/// envelope (the ring's orders move in healthy records too, so its alarm stands at 1.05), and
/// the magnitude fit, choosing within that pair, named the sun (residual 0.05 against the
/// planet's 0.30) while the ring fitted almost as well (0.09). The third hypothesis now
/// counts where it has no exclusive line (`indicator::place_by_magnitude_fit`): the record
/// reads "ring or sun", and no fault of the fleet gets a wrong name.
#[test]
fn a_ring_fault_the_fit_cannot_tell_from_the_sun_reads_ring_or_sun() {
    let rows = rows_without_wrong_names("80/40/20 P3", 10, 4, 2);
    let r = rows
        .iter()
        .find(|r| r["id"] == "rec-0009")
        .expect("record 9");
    assert_eq!(r["label"], "ring:large", "{r}");
    assert_eq!(r["location"], "ring or sun", "{r}");
    let residual = |h: &str| r["fit"][h]["residual"].as_f64().unwrap();
    assert!(residual("sun") < residual("ring"), "{r}");
    assert!(residual("ring") < 0.4 * residual("planet"), "{r}");
}

/// 82/38/22 P5 behind a weak window, energy at harmonics 3-7, seed 8: the healthy mesh mostly
/// cancels among the 5 planets, and a large sun fault's sidebands stand ten times over the
/// healthy lines the speed search reads. Two of them lie 2.16 orders under the lines at 245
/// and 250, where those fall at a scale 0.74 % low, and the 4th harmonic's line sits at the
/// floor: scored by the healthy lines alone the speed came out 0.74 % low, every line was
/// read off its bin, and the fault was named ring. Each hypothesis's strongest fault lines now
/// score the search too (`plan::speed_fault_lines`): the speed is found within 0.01 % of the
/// true one and the fault is named sun.
#[test]
fn a_large_sun_faults_sidebands_do_not_steer_the_speed() {
    let (_, dir) = synthesized("82/38/22 P5 weak high", 8, 2, 2);
    let rows = diagnose(dir.path());
    let file = hdf5::File::open(dir.path().join("fleet.h5")).unwrap();
    let truth: Vec<f64> = file.attr("true_rpm").unwrap().read_raw().unwrap();
    let r = rows
        .iter()
        .find(|r| r["id"] == "rec-0008")
        .expect("record 8");
    assert_eq!(r["label"], "sun:large", "{r}");
    let refined = r["refined_rpm"].as_f64().unwrap();
    assert!(
        (refined / truth[8] - 1.0).abs() < 1e-4,
        "{refined} against {}",
        truth[8]
    );
    assert_eq!(r["location"], "sun", "{r}");
    for (r, t) in rows.iter().zip(&truth) {
        let refined = r["refined_rpm"].as_f64().unwrap();
        assert!((refined / t - 1.0).abs() < 1e-3, "{r}");
    }
}

/// The paper's rig on seed 7 (2 records a case): a moderate planet fault whose ALR and
/// envelope scores stand just under their alarms lifts the sun's net envelope score past its
/// alarm, so the envelope alone names the sun, which has no exclusive comb line. The comb's
/// fit reads the planet explaining all of the change (0.37, nothing left) and the ring and
/// the sun explaining less than they leave (0.29-0.32 against 0.39): it read "ring or sun",
/// and is now named planet (`indicator::FIT_EXPLAINS_ALL`).
#[test]
fn a_planet_fault_the_envelope_reads_on_the_suns_orders_is_named_planet() {
    let rows = rows_without_wrong_names("paper-rig 84/28/28 P4", 7, 2, 2);
    let planets: Vec<&Value> = rows
        .iter()
        .filter(|r| r["label"].as_str().unwrap().starts_with("planet:"))
        .collect();
    assert_eq!(planets.len(), 4);
    for r in &planets {
        assert_eq!(r["location"], "planet", "{r}");
    }
    let f = |v: &Value| v.as_f64().unwrap();
    let by_envelope: Vec<&&Value> = planets
        .iter()
        .filter(|r| r["evidence"] == "envelope")
        .collect();
    assert_eq!(by_envelope.len(), 1, "{planets:?}");
    let r = by_envelope[0];
    assert!(
        f(&r["envelope"]["sun"]) > f(&r["envelope_alarm"]["sun"]),
        "{r}"
    );
    assert!(
        f(&r["envelope"]["planet"]) < f(&r["envelope_alarm"]["planet"]),
        "{r}"
    );
}

/// The paper's rig on seed 13: the planet's envelope alarm is learnt at 0.32 from three
/// baseline records, and healthy records read the planet's envelope orders over it while
/// their ALR stays under its alarm: three on 2 orders at 1.1-1.8 times, one on 3 orders at
/// 1.08 times. The envelope alone now names a fault on 2 orders only at twice its alarm
/// (`indicator::ENVELOPE_FEW_ORDERS`), and against an ALR that assessed the hypothesis and
/// found it quiet only at 1.25 times (`indicator::ENVELOPE_CONTESTED`), twice on 3 orders: no
/// healthy record alarms, and the planet faults of the same fleet are still found.
#[test]
fn the_envelope_alone_on_thin_evidence_does_not_alarm_the_healthy_rig() {
    let (geometry, dir) = synthesized("paper-rig 84/28/28 P4", 13, 1, 10);
    let rows = diagnose(dir.path());
    let f = |v: &Value| v.as_f64().unwrap();
    let healthy: Vec<&Value> = rows.iter().filter(|r| r["label"] == "healthy").collect();
    assert_eq!(healthy.len(), 10);
    // The case: healthy records whose two planet orders stand over their alarm.
    let over = healthy
        .iter()
        .filter(|r| {
            r["envelope_lines"]["planet"] == 2
                && f(&r["envelope"]["planet"]) > f(&r["envelope_alarm"]["planet"])
        })
        .count();
    assert!(over >= 3, "{healthy:?}");
    for r in &healthy {
        assert_eq!(r["location"], "healthy", "{r}");
    }
    let v = verdicts(geometry.name, &rows);
    assert!(v.wrong.is_empty(), "{:?}", v.wrong);
    let large: Vec<&Value> = rows
        .iter()
        .filter(|r| r["label"] == "planet:large")
        .collect();
    assert!(!large.is_empty());
    assert!(large.iter().all(|r| r["location"] == "planet"), "{large:?}");
}

/// 84/21/31 P3 (seed 34, 40 healthy records): two moderate sun faults read the ring's
/// envelope orders, which the sun's window cross-terms reach, at 1.9 times their alarm and
/// were named ring, while the ring's own comb lines stood at 0.01-0.09 of their alarm and the
/// sun's at 0.8 of its. An envelope verdict the named hypothesis's own lines deny goes to the
/// fault reaching its orders (`indicator::name_the_reaching_fault`).
#[test]
fn a_ring_verdict_the_rings_own_lines_deny_goes_to_the_sun() {
    let rows = rows_without_wrong_names("84/21/31 P3", 34, 2, 40);
    let f = |v: &Value| v.as_f64().unwrap();
    let sun = faults_all_named(&rows, "sun", 4);
    // The case: the envelope decided, on the ring's orders, with the sun's ALR under its alarm.
    let moved = sun
        .iter()
        .filter(|r| {
            r["evidence"] == "envelope"
                && f(&r["envelope"]["ring"]) > f(&r["envelope_alarm"]["ring"])
                && f(&r["alr"]["sun"]) < f(&r["alarm"]["sun"])
        })
        .count();
    assert_eq!(moved, 2, "{sun:?}");
}

/// 72/36/18 P6 (seed 23, 40 healthy records): the ring and the sun share every comb line,
/// and two ring faults the envelope named ring were named sun by the shared lines' change
/// (the sun leaving none of it unexplained). Their magnitude patterns fit ring 0.115 and
/// 0.138 against sun 0.56-0.69: the fit's override now takes a fit that good
/// (`indicator::FIT_OVERRIDE`), and every ring fault of the fleet is named ring.
#[test]
fn a_ring_fault_whose_pattern_fits_far_best_is_not_named_sun() {
    let rows = rows_without_wrong_names("72/36/18 P6 weak", 23, 2, 40);
    let ring = faults_all_named(&rows, "ring", 4);
    // The case: the pattern fits the ring well, but not under the old 0.1.
    let f = |v: &Value| v.as_f64().unwrap();
    assert!(
        ring.iter().any(
            |r| f(&r["fit"]["ring"]["residual"]) > 0.1 && f(&r["fit"]["sun"]["residual"]) > 0.5
        ),
        "{ring:?}"
    );
}

/// A moderate planet fault of the paper's rig (seed 8, the long sweep's) lifts 62 exclusive
/// lines a little over the floor, where the healthy records keep 16: its ALR, a mean, read
/// 0.36 against an alarm of 0.61 and the record read healthy. Its total log change (the ALR
/// times its lines) stands 1.4 times the total's learnt alarm, and names the planet
/// (`indicator::name_many_lines_raised`); the fleet's healthy records stay healthy.
#[test]
fn a_planet_fault_lifting_many_lines_a_little_is_found() {
    let rows = rows_without_wrong_names("paper-rig 84/28/28 P4", 8, 2, 2);
    let f = |v: &Value| v.as_f64().unwrap();
    let planet = faults_all_named(&rows, "planet", 4);
    // The case: named though its ALR stands under its alarm, on many more lines.
    let by_total: Vec<&&Value> = planet
        .iter()
        .filter(|r| f(&r["alr"]["planet"]) < f(&r["alarm"]["planet"]))
        .collect();
    assert_eq!(by_total.len(), 1, "{planet:?}");
    let r = by_total[0];
    assert_eq!(
        (&r["label"], &r["evidence"]),
        (&json!("planet:moderate"), &json!("alr"))
    );
    assert!(
        r["lines"]["planet"]["exclusive"].as_u64().unwrap() > 32,
        "{r}"
    );
    assert!(f(&r["margin"]) > 1.0, "{r}");
    for r in rows.iter().filter(|r| r["label"] == "healthy") {
        assert_eq!(r["location"], "healthy", "{r}");
    }
}

/// Healthy records whose ALR alone reads one hypothesis a little past its learnt alarm, on no
/// more lines than healthy records keep, with nothing else in the record speaking of a fault
/// (`indicator::doubt_thin_alarm`): on the paper's rig (seed 15) a healthy record read the
/// planet's exclusive lines at 1.13 times on 9 lines, on 68/22/23 P5 high (seed 13) one at
/// 1.38 times on 3 lines, and both were named planet; on seed 32 two read the ring's shared
/// lines, which the healthy records never assessed, at 1.02-1.12 times its floor alarm. They
/// read healthy, the faults of the same fleets are still found, and every record keeps its
/// margin.
#[test]
fn a_thin_alr_score_nothing_else_supports_does_not_alarm() {
    for (name, seed, id, hypothesis) in [
        ("paper-rig 84/28/28 P4", 15, "rec-0007", "planet"),
        ("68/22/23 P5 high", 13, "rec-0008", "planet"),
        ("68/22/23 P5 high", 32, "rec-0001", "ring"),
    ] {
        let rows = rows_without_wrong_names(name, seed, 1, 10);
        let r = rows.iter().find(|r| r["id"] == id).expect(id);
        let f = |v: &Value| v.as_f64().unwrap();
        assert_eq!(r["label"], "healthy", "{r}");
        assert_eq!(r["location"], "healthy", "{r}");
        // The case: the hypothesis's score past its alarm, the margin reported.
        assert!(
            f(&r["score"][hypothesis]) > f(&r["alarm"][hypothesis]),
            "{r}"
        );
        assert!(f(&r["margin"]) > 1.0 && f(&r["margin"]) < 1.5, "{r}");
        for other in rows.iter().filter(|r| r["label"] == "healthy") {
            assert_eq!(other["location"], "healthy", "{name} {other}");
        }
        let large: Vec<&Value> = rows
            .iter()
            .filter(|r| r["label"].as_str().unwrap().ends_with(":large"))
            .collect();
        assert_eq!(large.len(), 3, "{name}");
        for r in large {
            let truth = r["label"].as_str().unwrap().split(':').next().unwrap();
            let location = r["location"].as_str().unwrap();
            assert!(location.split(" or ").any(|l| l == truth), "{name} {r}");
        }
    }
}

/// The on-demand table: 3 seeds, 2 records per fault and depth. Prints one line per
/// geometry (located / records, the wrong verdicts); fails where a geometry outside
/// [`KNOWN_FAILURES`] names a wrong hypothesis or raises a false alarm.
#[test]
#[ignore = "the long sweep (a few minutes): cargo test --test geometries -- --ignored"]
fn geometry_table_over_three_seeds() {
    let mut totals: BTreeMap<&str, Verdicts> = BTreeMap::new();
    for seed in [7, 8, 9] {
        for (name, v) in sweep(seed, 2) {
            let t = totals.entry(name).or_default();
            t.rows += v.rows;
            t.ambiguous.extend(v.ambiguous);
            t.wrong.extend(v.wrong);
        }
    }
    let mut unexpected = Vec::new();
    println!("| geometry | located | between two | wrong |");
    for geometry in &GEOMETRIES {
        let v = &totals[geometry.name];
        println!(
            "| {} | {}/{} | {} | {} |",
            geometry.name,
            v.rows - v.wrong.len() - v.ambiguous.len(),
            v.rows,
            v.ambiguous.len(),
            v.wrong.join(", ")
        );
        let known = KNOWN_FAILURES.iter().any(|(k, ..)| *k == geometry.name);
        if !known && !v.wrong.is_empty() {
            unexpected.push(format!("{}: {:?}", geometry.name, v.wrong));
        }
    }
    assert!(unexpected.is_empty(), "{}", unexpected.join("\n"));
}

/// Geometries whose healthy records raise alarms on the healthy sweep's seeds, with the count
/// of 30 and why.
/// None since `indicator::doubt_thin_alarm`: 68/22/23 P5 high raised one (seed 13, the
/// planet's ALR at 1.38 times its learnt alarm on 3 lines).
const KNOWN_FALSE_ALARMS: &[(&str, usize, &str)] = &[];

/// False alarms on more healthy records than the table's two per seed: 10 per seed on 3 other
/// seeds (and one record per fault at depth 0.2, which is not judged here). Prints the count
/// per geometry; fails where it differs from [`KNOWN_FALSE_ALARMS`].
#[test]
#[ignore = "the healthy sweep (a minute or two): cargo test --test geometries -- --ignored"]
fn healthy_records_raise_no_alarm_over_more_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let mut report = Vec::new();
    for geometry in &GEOMETRIES {
        let mut alarms = Vec::new();
        for seed in [11, 12, 13] {
            let d = dir
                .path()
                .join(format!("{}_{seed}", geometry.name.replace(['/', ' '], "_")));
            synth(&d, geometry, seed, 1, 10);
            for r in diagnose(&d) {
                let label = r["label"].as_str().unwrap();
                let location = r["location"].as_str().unwrap();
                if label.starts_with("healthy") && location != "healthy" {
                    alarms.push(format!("seed {seed} {} -> {location}", r["id"]));
                }
            }
        }
        println!(
            "| {} | {} of 30 | {} |",
            geometry.name,
            alarms.len(),
            alarms.join(", ")
        );
        let known = KNOWN_FALSE_ALARMS
            .iter()
            .find(|(n, ..)| *n == geometry.name)
            .map_or(0, |k| k.1);
        if alarms.len() != known {
            report.push(format!(
                "{}: {} false alarms, recorded {known}: {alarms:?}",
                geometry.name,
                alarms.len()
            ));
        }
    }
    assert!(report.is_empty(), "{}", report.join("\n"));
}
