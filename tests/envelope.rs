//! The envelope witness end to end (issue #7): archives of the hard geometry diagnosed through
//! `run_job`, as `diagnose` does.

use crate::common;

use epicycle::backend::cpu::CpuBackend;
use epicycle::fleet::pipeline::{run_job, Job};
use epicycle::fleet::source::SourceOptions;
use epicycle::method::geometry::{Fault, GearboxSpec};
use epicycle::method::indicator::{Location, Witness};
use epicycle::method::plan::DiagnosisConfig;
use epicycle::simulate::synth::{FleetConfig, SensorConfig};

/// Na=84/Ns=21/Np=31/P=3 (the exclusive sun comb is empty), a window weight of 0.2 and the
/// strongest mesh harmonic at 5.
fn hard_fleet(seed: u64) -> FleetConfig {
    FleetConfig {
        gearbox: GearboxSpec::new(84, 21, 31, 3),
        sensor: SensorConfig::partly_windowed_resonant(),
        nominal_rpm: 480.0,
        cases: Fault::ALL
            .iter()
            .flat_map(|&f| [0.2, 0.5].map(move |d| (f, d)))
            .collect(),
        records_per_case: 2,
        healthy_records: 4,
        seed,
        ..FleetConfig::default()
    }
}

#[test]
fn hard_geometry_faults_are_located_with_the_envelope() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = hard_fleet(11);
    let (base, test, truth) = common::write_fleet(dir.path(), &cfg);
    let mut config = DiagnosisConfig::default();
    // The harmonics part A would choose from the data.
    config.model.mesh_harmonics = vec![4, 5, 6];
    let job = Job {
        baseline: Some(&base),
        baseline_map: None,
        inputs: &[test],
        options: SourceOptions {
            chunk_records: 8,
            ..SourceOptions::default()
        },
        config,
        skip: None,
    };
    let mut rows = Vec::new();
    run_job(&job, &CpuBackend, |o| rows.push(o)).unwrap();
    assert_eq!(rows.len(), truth.len());
    for (row, t) in rows.iter().zip(&truth) {
        let d = row.result.as_ref().unwrap();
        eprintln!(
            "{}: {:?} {:?} by {:?} agree {} alr {:?} env {:?}",
            t.label,
            d.location,
            d.severity,
            d.witness,
            d.agree,
            d.alr.map(|a| (a.value, a.lines)),
            d.envelope.map(|a| (a.value, a.lines))
        );
        let want = t.fault.map_or(Location::Healthy, Location::from);
        assert_eq!(d.location, want, "{}", t.label);
        if t.fault.is_some() {
            assert!(
                matches!(d.witness, Witness::Envelope | Witness::Both),
                "{}: {:?}",
                t.label,
                d.witness
            );
        }
    }
}
