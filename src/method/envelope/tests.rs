use super::*;
use crate::backend::cpu::prepare;
use crate::method::geometry::GearboxSpec;
use crate::method::indicator::combine_baseline;
use crate::method::plan::{DiagnosisConfig, Plan};
use crate::method::spectrum::SpectrumAnalyzer;
use crate::simulate::synth::{FleetConfig, SensorConfig};

thread_local! {
    /// The transform lengths asked of [`transforms`] on this thread.
    pub(super) static ASKED: RefCell<Vec<usize>> = const { RefCell::new(Vec::new()) };
}

fn asked(run: impl FnOnce()) -> Vec<usize> {
    ASKED.with(|a| a.borrow_mut().clear());
    run();
    let mut lengths = ASKED.with(|a| a.take());
    lengths.sort_unstable();
    lengths.dedup();
    lengths
}

/// The transforms planned ahead at the start of a run are the ones a record's lines then ask
/// for, so that the first record finds them planned: on the paper's box (whose bands take two
/// lengths) and on Na=84/P=3 at a low sample rate.
#[test]
fn the_transforms_planned_ahead_are_those_the_records_take() {
    for (spec, rpm, n, fs, harmonics) in [
        (
            GearboxSpec::new(100, 28, 36, 4),
            913.0,
            1 << 16,
            12_000.0,
            vec![1, 2, 3],
        ),
        (
            GearboxSpec::new(84, 21, 31, 3),
            480.0,
            3 << 14,
            1_200.0,
            vec![1, 2, 3, 4],
        ),
    ] {
        let gearbox = Gearbox::new(spec).unwrap();
        let mut config = DiagnosisConfig::default();
        config.model.mesh_harmonics = harmonics;
        let plan = Plan::new(gearbox, config, rpm, fs / n as f64).unwrap();
        let fc = plan.nominal.carrier_hz;
        let df = fs / n as f64;
        let analyzer = SpectrumAnalyzer::new(n, fs);
        let noise: Vec<f32> = (0..n)
            .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) + (i as f32 * 0.37).sin())
            .collect();
        let ahead = asked(|| plan.envelope.plan_transforms(fc, df, n / 2 + 1));
        let taken = asked(|| {
            analyzer.with_transform(&noise, |x| {
                plan.envelope.measure(x, df, fc, &plan.config.comb);
            })
        });
        assert!(!ahead.is_empty(), "{rpm} rpm: nothing planned");
        assert_eq!(ahead, taken, "{rpm} rpm");
    }
}

/// Envelope scores (ring, sun, planet) and the ALRs of every test record of a fleet, with the
/// record's fault and depth.
fn scores(cfg: &FleetConfig, config: DiagnosisConfig) -> Vec<(Option<Fault>, f64, [Alr; 3])> {
    let fleet = cfg.generate().unwrap();
    let n = cfg.sensor.n_samples;
    let fs = cfg.sensor.sample_rate_hz;
    let plan = Plan::new(
        fleet.gearbox.clone(),
        config,
        cfg.nominal_rpm,
        fs / n as f64,
    )
    .unwrap();
    let analyzer = SpectrumAnalyzer::new(n, fs);
    let lines = |r: &crate::simulate::synth::SynthRecord| {
        let samples: Vec<f32> = r.signal.iter().map(|&v| v as f32).collect();
        prepare(&plan, &analyzer, &samples, r.input_rpm)
            .unwrap()
            .envelope
    };
    let base: Vec<Vec<LineMeasure>> = fleet.baseline.iter().map(lines).collect();
    let refs: Vec<&[LineMeasure]> = base.iter().map(|b| b.as_slice()).collect();
    let baseline = combine_baseline(&refs);
    fleet
        .test
        .iter()
        .map(|r| {
            (
                r.fault,
                r.depth,
                plan.envelope.witness(&lines(r), &baseline),
            )
        })
        .collect()
}

fn cases(depths: &[f64]) -> Vec<(Fault, f64)> {
    Fault::ALL
        .iter()
        .flat_map(|&f| depths.iter().map(move |&d| (f, d)))
        .collect()
}

/// The hard case: Na=84/Ns=21/Np=31/P=3 (the exclusive sun comb is empty), a partly
/// windowed path and resonance-shaped harmonic gains with the strongest at 5.
fn hard_fleet() -> (FleetConfig, DiagnosisConfig) {
    let cfg = FleetConfig {
        gearbox: GearboxSpec::new(84, 21, 31, 3),
        sensor: SensorConfig::partly_windowed_resonant(),
        nominal_rpm: 480.0,
        cases: cases(&[0.2, 0.5]),
        ..FleetConfig::default()
    };
    let mut config = DiagnosisConfig::default();
    config.model.mesh_harmonics = vec![4, 5, 6];
    (cfg, config)
}

fn paper_fleet() -> (FleetConfig, DiagnosisConfig) {
    let cfg = FleetConfig {
        cases: cases(&[0.2, 0.5]),
        ..FleetConfig::default()
    };
    (cfg, DiagnosisConfig::default())
}

/// Asserts that the envelope names each record's true fault: healthy records stay under the
/// alarm on every hypothesis that rests on enough lines; a faulty record's own score clears
/// the alarm and beats every other hypothesis's by `margin`.
fn assert_witness_locates(name: &str, cfg: &FleetConfig, config: DiagnosisConfig, margin: f64) {
    let levels = config.envelope.thresholds;
    let results = scores(cfg, config);
    assert!(results.iter().any(|r| r.0.is_none()) && results.iter().any(|r| r.0.is_some()));
    for (fault, depth, s) in results {
        let counted = |a: &Alr| {
            if a.lines >= levels.min_lines {
                a.value
            } else {
                0.0
            }
        };
        let text = format!("{name} {fault:?} {depth}: {s:?}");
        match fault {
            None => assert!(s.iter().all(|a| counted(a) < 0.5 * levels.alarm), "{text}"),
            Some(f) => {
                let own = counted(&s[f.index()]);
                assert!(own >= levels.alarm, "{text}");
                for g in Fault::ALL.into_iter().filter(|&g| g != f) {
                    assert!(own > margin * counted(&s[g.index()]), "{text}");
                }
            }
        }
    }
}

#[test]
fn witness_locates_faults_on_a_partly_windowed_path_with_resonant_harmonics() {
    let (cfg, config) = hard_fleet();
    assert_witness_locates("84/21/31/3", &cfg, config, 2.0);
}

#[test]
fn witness_locates_faults_on_the_paper_box() {
    let (cfg, config) = paper_fleet();
    // Without the sun's cross-terms counted as shared on the planet's dense orders (see
    // `EnvelopePlan::new`), a sun fault's planet score ran close behind its sun score.
    assert_witness_locates("paper", &cfg, config, 2.0);
}

#[test]
fn sun_orders_of_the_hard_geometry_are_shared_with_the_ring() {
    let (cfg, config) = hard_fleet();
    let g = Gearbox::new(cfg.gearbox.clone()).unwrap();
    let plan = Plan::new(g, config, cfg.nominal_rpm, 12_000.0 / 32_768.0).unwrap();
    let e = &plan.envelope;
    let sun: Vec<&EnvelopeOrder> = e.orders.iter().filter(|o| o.fault == Fault::Sun).collect();
    assert!(!sun.is_empty());
    // 12·k ± 1 all fall on the ring's 3·k ± 1 within the reach of the bands (11 also near
    // the planet's 4·84/31 = 10.84).
    for o in &sun {
        assert!(o.shared_with & (1 << Fault::Ring.index()) != 0, "{o:?}");
    }
    // The planet's orders (84/31 = 2.71·k ± 1) are mostly its own.
    let planet = e.orders.iter().filter(|o| o.fault == Fault::Planet);
    assert!(planet.clone().filter(|o| !o.is_shared()).count() > planet.count() / 2);
    let w = plan.warnings();
    assert!(
        w.iter().any(|m| m.contains("every sun envelope order")),
        "{w:?}"
    );
    // Each band stays within half a mesh order of its harmonic.
    for b in &e.bands {
        let c = b.harmonic as f64 * 84.0;
        assert!(
            b.lo_order >= c - 42.0 && b.hi_order <= c + 42.0 && b.reach > 3.0,
            "{b:?}"
        );
    }
}

/// A sun fault's window cross-terms `l·(1 + Na/Ns) + P·j` land on the ring's orders when
/// `l·(1 + Na/Ns)` is whole within the orders measured: l = 3 gives 15 on Na=84/Ns=21/P=3,
/// l = 2 gives 6 on 72/36/P=6; on the paper's box 100/28 it takes l = 7, beyond max_k = 6.
/// A planet reaches them when `l·Na/Np` is whole within the resolution (80/20 at l = 1).
#[test]
fn cross_terms_that_reach_the_ring_orders_are_known() {
    let reached = |spec: GearboxSpec| {
        let g = Gearbox::new(spec).unwrap();
        let plan = Plan::new(g, DiagnosisConfig::default(), 1400.0, 20_000.0 / 65_536.0).unwrap();
        plan.envelope.reached_by[Fault::Ring.index()]
    };
    let (sun, planet) = (1 << Fault::Sun.index(), 1 << Fault::Planet.index());
    assert_eq!(reached(GearboxSpec::new(84, 21, 31, 3)) & sun, sun);
    assert_eq!(reached(GearboxSpec::new(72, 36, 18, 6)) & sun, sun);
    // 80/40/P3: the sun reaches only multiples of 3, all shared with the planet already.
    assert_eq!(reached(GearboxSpec::new(80, 40, 20, 3)), planet);
    assert_eq!(reached(GearboxSpec::paper_simulation()) & sun, 0);
}

#[test]
fn paper_box_orders_follow_the_kinematics() {
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    let plan = Plan::new(g.clone(), DiagnosisConfig::default(), 913.0, 0.1).unwrap();
    let e = &plan.envelope;
    let has = |f: Fault, order: f64| {
        e.orders
            .iter()
            .any(|o| o.fault == f && (o.order - order).abs() < 1e-9)
    };
    assert!(has(Fault::Ring, 4.0) && has(Fault::Ring, 3.0) && has(Fault::Ring, 8.0));
    let s = 4.0 * 100.0 / 28.0;
    assert!(has(Fault::Sun, s) && has(Fault::Sun, s - 1.0) && has(Fault::Sun, s + 1.0));
    let p = 100.0 / 36.0;
    assert!(has(Fault::Planet, p) && has(Fault::Planet, 2.0 * p + 1.0));
    // 9·(100/36) = 25 lies on the ring's 6·4 + 1: shared; nearly all the rest is exclusive.
    let ring_25 = e
        .orders
        .iter()
        .find(|o| o.fault == Fault::Ring && o.order == 25.0);
    assert_eq!(ring_25.unwrap().shared_with, 1 << Fault::Planet.index());
    let shared = e.orders.iter().filter(|o| o.is_shared()).count();
    assert!(shared * 10 < e.orders.len(), "{:?}", e.orders);
    assert!(e.orders.iter().all(|o| o.order >= 1.0));
    assert_eq!(e.n_lines(), 3 * e.orders.len());
    // Switched off, no order is measured and every score is empty.
    let mut config = DiagnosisConfig::default();
    config.envelope.enabled = false;
    let off = Plan::new(g, config, 913.0, 0.1).unwrap();
    assert!(off.envelope.orders.is_empty());
    assert_eq!(off.envelope.witness(&[], &[]), [Alr::default(); 3]);
}

/// An amplitude-modulated tone: the envelope spectrum reads the modulation index at the
/// modulation frequency, and nothing at a frequency it does not hold.
#[test]
fn envelope_spectrum_reads_modulation_depth() {
    let (n, fs) = (1 << 14, 8192.0);
    let analyzer = SpectrumAnalyzer::new(n, fs);
    let (carrier, fmod, depth) = (1000.0, 37.0, 0.3);
    let signal: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 / fs;
            let tau = 2.0 * std::f64::consts::PI;
            2.0 * (1.0 + depth * (tau * fmod * t).cos()) * (tau * carrier * t + 0.4).cos()
        })
        .collect();
    let df = analyzer.df();
    let spectrum = analyzer.with_transform(&signal, |x| {
        let (lo, hi) = ((800.0 / df) as usize, (1200.0 / df) as usize);
        envelope_spectrum(&x[lo..=hi], usize::MAX).unwrap()
    });
    let at = |hz: f64| spectrum[(hz / df).round() as usize];
    assert!((at(fmod) - depth).abs() < 0.01 * depth, "{}", at(fmod));
    assert!(
        at(2.0 * fmod) < 1e-3 && at(53.0) < 1e-3,
        "{} {}",
        at(2.0 * fmod),
        at(53.0)
    );
    // No energy in the band: no spectrum rather than a division by zero.
    assert!(envelope_spectrum(
        &vec![rustfft::num_complex::Complex64::new(0.0, 0.0); 64],
        32
    )
    .is_none());
    // Only the bins asked for come back.
    let short = analyzer.with_transform(&signal, |x| {
        let (lo, hi) = ((800.0 / df) as usize, (1200.0 / df) as usize);
        envelope_spectrum(&x[lo..=hi], 100).unwrap()
    });
    assert_eq!(short.len(), 100);
    assert_eq!(short[..], spectrum[..100]);
}

/// The envelope relative to its mean does not depend on the band's unit: a band 2^60 or 2^-70
/// times as large (whose |a|² and spectrum overflow or underflow f32) reads bit for bit as the
/// band itself, and a band of ordinary size is not taken twice.
#[test]
fn envelope_spectrum_is_the_same_in_any_unit() {
    let (n, fs) = (1 << 14, 8192.0);
    let analyzer = SpectrumAnalyzer::new(n, fs);
    let tau = 2.0 * std::f64::consts::PI;
    let signal: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 / fs;
            2.0 * (1.0 + 0.3 * (tau * 37.0 * t).cos()) * (tau * 1000.0 * t + 0.4).cos()
        })
        .collect();
    let df = analyzer.df();
    let band: Vec<Complex32> = analyzer.with_transform(&signal, |x| {
        let (lo, hi) = ((800.0 / df) as usize, (1200.0 / df) as usize);
        x[lo..=hi]
            .iter()
            .map(|c| {
                let c = c.c64();
                Complex32::new(c.re as f32, c.im as f32)
            })
            .collect()
    });
    let unit = envelope_spectrum(&band, usize::MAX).unwrap();
    for e in [60, -70] {
        let k = 2f32.powi(e);
        let scaled: Vec<Complex32> = band.iter().map(|c| c * k).collect();
        assert_eq!(
            envelope_spectrum(&scaled, usize::MAX).as_deref(),
            Some(&unit[..]),
            "×2^{e}"
        );
    }
    // 2^60 overflows f32 in |a|²: without the second try it is no spectrum at all.
    let mut work = Work {
        band: Vec::new(),
        scratch: Vec::new(),
        envelope: Vec::new(),
        spectrum: Vec::new(),
        hann: periodic_hann(envelope_length(band.len())),
    };
    let (inverse, forward) = transforms(work.hann.len());
    work.scratch.resize(
        inverse
            .get_inplace_scratch_len()
            .max(forward.get_scratch_len()),
        Complex32::new(0.0, 0.0),
    );
    let huge: Vec<Complex32> = band.iter().map(|c| c * 2f32.powi(60)).collect();
    let once = envelope_spectrum_scaled(&mut work, &huge, usize::MAX, 1.0, &*inverse, &*forward);
    assert!(matches!(once, Attempt::OutOfRange));
    let plain = envelope_spectrum_scaled(&mut work, &band, usize::MAX, 1.0, &*inverse, &*forward);
    assert!(matches!(plain, Attempt::Done(Some(ref s)) if *s == unit));
}

/// A witness score that is not a finite number (a line measured as infinite: inf/inf gave NaN
/// further on) rests on no line: NaN read as the strongest evidence.
#[test]
fn a_witness_score_that_is_not_a_number_counts_for_nothing() {
    let g = Gearbox::new(GearboxSpec::paper_simulation()).unwrap();
    let plan = Plan::new(g, DiagnosisConfig::default(), 913.0, 0.1).unwrap();
    let e = &plan.envelope;
    let line = |m: f64| LineMeasure {
        magnitude: m,
        limit: 0.001,
        half_width: 1,
    };
    let baseline = vec![line(0.01); e.n_lines()];
    let mut record = vec![line(0.02); e.n_lines()];
    let ring = e
        .orders
        .iter()
        .position(|o| o.fault == Fault::Ring && !o.is_shared())
        .unwrap();
    let moved = e.witness(&record, &baseline);
    assert!(moved[Fault::Ring.index()].lines > 0 && moved[0].value > 0.0);
    record[ring].magnitude = f64::INFINITY;
    let scores = e.witness(&record, &baseline);
    assert!(scores.iter().all(|s| s.value.is_finite()), "{scores:?}");
    // The ring's exclusive orders are dropped; what is left is its shared orders' net score.
    let ring_now = scores[Fault::Ring.index()];
    assert!(
        ring_now.lines < moved[Fault::Ring.index()].lines,
        "{ring_now:?}"
    );
    assert_eq!(ring_now.value, 0.0);
}

/// The envelope's length is the smallest 2^k or 3·2^k of at least 1.5 times the band (plus
/// the margin): never shorter, and no such length between.
#[test]
fn envelope_lengths_are_the_smallest_of_two_and_three_times_powers_of_two() {
    let fast = |m: usize| m.is_power_of_two() || (m.is_multiple_of(3) && (m / 3).is_power_of_two());
    for band in (1..200_000)
        .step_by(97)
        .chain([50_005, 52_399, 54_792, 65_536])
    {
        let m = envelope_length(band);
        let min = (band + band / 2 + 16).max(64);
        assert!(m >= min && fast(m), "band {band}: m {m}");
        assert!(
            !(min..m).any(fast),
            "band {band}: m {m} is not the smallest"
        );
        // The real FFT's half and the GPU's thirds are whole.
        assert!(m.is_multiple_of(2) && (m.is_power_of_two() || (m / 6).is_power_of_two()));
    }
    assert_eq!(envelope_length(54_792), 98_304);
    assert_eq!(envelope_length(40_000), 65_536);
}
