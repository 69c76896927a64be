//! Mutated copies of a valid archive (bytes flipped at seeded random offsets, truncation at
//! many offsets, in the superblock, the object headers, B-trees and heaps, and the data):
//! `diagnose` over them and one good file never crashes, gives every mutant rows or an error
//! row, and leaves the good file's rows intact. The same mutations, many more of them, also go
//! through the in-process ingest that the fuzz target drives (`fuzz/`), which must not panic.

use crate::common;

use common::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// `count` mutants of `bytes`: half with 1-8 bytes flipped (half of those within the first
/// 4 KiB and the last 1 KiB, where the metadata lives), half truncated.
fn mutants(bytes: &[u8], count: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let len = bytes.len();
    let meta_offset = |rng: &mut ChaCha8Rng| {
        if rng.gen_bool(0.8) {
            rng.gen_range(0..len.min(4096))
        } else {
            rng.gen_range(len.saturating_sub(1024)..len)
        }
    };
    (0..count)
        .map(|i| {
            if i % 2 == 0 {
                let mut m = bytes.to_vec();
                for _ in 0..rng.gen_range(1..=8) {
                    let at = if rng.gen_bool(0.5) {
                        meta_offset(&mut rng)
                    } else {
                        rng.gen_range(0..len)
                    };
                    m[at] ^= rng.gen_range(1..=255u8);
                }
                m
            } else {
                // Truncations: fixed points through the superblock, then random ones.
                let fixed = [0, 4, 8, 24, 48, 96, 200, 400, 800, 1500, 3000, 6000];
                let cut = match fixed.get(i / 2) {
                    Some(&c) => c.min(len - 1),
                    None => rng.gen_range(1..len),
                };
                bytes[..cut].to_vec()
            }
        })
        .collect()
}

#[test]
fn diagnose_survives_mutated_archives() {
    let root = tempfile::tempdir().unwrap();
    let config = fleet_config(&[], 1, 21);
    let (base, good, truth) = write_fleet(root.path(), &config);
    let dir = root.path().join("inputs");
    std::fs::create_dir(&dir).unwrap();
    std::fs::copy(&good, dir.join("good.h5")).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let count = 48;
    for (i, m) in mutants(&bytes, count, 7).iter().enumerate() {
        std::fs::write(dir.join(format!("m{i:02}.h5")), m).unwrap();
    }
    let solo = json_lines(&stdout(&diagnose_paths(&good, &base, &[])));
    assert_eq!(solo.len(), truth.len());

    let out = diagnose_paths(&dir, &base, &[]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let rows = json_lines(&stdout(&out));
    let of = |name: &str| -> Vec<&serde_json::Value> {
        rows.iter()
            .filter(|r| Path::new(r["file"].as_str().unwrap()).ends_with(name))
            .collect()
    };
    let good_rows = of("good.h5");
    assert_eq!(good_rows.len(), truth.len());
    for (g, s) in good_rows.iter().zip(&solo) {
        assert!(g["error"].is_null(), "{g}");
        assert_eq!(g["location"], s["location"]);
        assert_eq!(g["alr"], s["alr"]);
    }
    let (mut whole, mut file_errors, mut record_errors, mut crashes) = (0, 0, 0, 0);
    let mut mutant_rows = 0;
    for i in 0..count {
        let name = format!("m{i:02}.h5");
        let r = of(&name);
        assert!(!r.is_empty(), "{name} has no row");
        mutant_rows += r.len();
        let errors: Vec<&str> = r.iter().filter_map(|row| row["error"].as_str()).collect();
        for e in &errors {
            // A crash of the HDF5 library is contained in its worker and said as such; a
            // panic or another exit of the worker would be our bug.
            assert!(!e.contains("panicked") && !e.contains("exit status"), "{e}");
            if e.contains("crashed") {
                assert!(
                    e.contains("the HDF5 library crashed reading this file (signal "),
                    "{e}"
                );
            }
            // Every error row is also on stderr.
            let first = e.lines().next().unwrap();
            assert!(err.contains(first), "{name}: {first} not on stderr");
        }
        crashes += errors.iter().filter(|e| e.contains("crashed")).count();
        if r.len() == 1 && r[0]["record"].is_null() {
            let e = r[0]["error"].as_str().expect("a file row is an error");
            assert!(e.contains(&name) && e.len() > name.len() + 10, "{e}");
            file_errors += 1;
            continue;
        }
        for (k, row) in r.iter().enumerate() {
            assert_eq!(row["record"], k, "{name}");
            match row["error"].as_str() {
                Some(e) => {
                    assert!(e.contains(&format!("{name}: record {k}")), "{e}");
                    record_errors += 1;
                }
                None => assert!(row["location"].is_string(), "{row}"),
            }
        }
        whole += errors.is_empty() as usize;
    }
    eprintln!(
        "{count} mutants: {whole} read whole, {file_errors} refused, {record_errors} record \
         errors, {crashes} worker crashes"
    );
    // Nothing but the good file's rows and the mutants' rows.
    assert_eq!(rows.len(), good_rows.len() + mutant_rows);
    assert!(file_errors > count / 4, "truncations must be refused");
}

/// The stable stand-in for `cargo fuzz run ingest`: the fuzz target's function over a few
/// hundred seeded mutants of a small archive. The HDF5 C library itself segfaults on some of
/// them (as `cargo fuzz` finds at once), so each is read in a worker: our code must never
/// panic (exit status 101), and a crash of the library must come back as an error.
#[test]
fn ingest_never_panics_on_mutants() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.h5");
    let signals: Vec<Vec<f64>> = (0..3)
        .map(|r| (0..64).map(|k| ((r * 64 + k) as f64).sin()).collect())
        .collect();
    let ids: Vec<String> = (0..3).map(|i| format!("rec-{i}")).collect();
    epicycle::fleet::archive::write_archive(
        &path,
        &epicycle::fleet::archive::ArchiveContents {
            gearbox: &epicycle::method::geometry::GearboxSpec::paper_simulation(),
            sample_rate_hz: 1000.0,
            signals: &signals,
            input_rpm: &[900.0, 910.0, 920.0],
            ids: Some(&ids),
            labels: Some(&ids),
            attributes: &[],
        },
    )
    .unwrap();
    let layout = epicycle::fleet::archive::Layout::default();
    let exe = Path::new(env!("CARGO_BIN_EXE_epicycle"));
    use epicycle::fleet::ingest::exercise;
    assert_eq!(exercise(&path, &layout, None).unwrap(), 3);
    assert_eq!(exercise(&path, &layout, Some(exe)).unwrap(), 3);
    let bytes = std::fs::read(&path).unwrap();
    let (mut ok, mut refused, mut crashed) = (0, 0, 0);
    for (i, m) in mutants(&bytes, 300, 99).iter().enumerate() {
        let mutant = dir.path().join(format!("mutant-{i}.h5"));
        std::fs::write(&mutant, m).unwrap();
        match exercise(&mutant, &layout, Some(exe)) {
            Ok(_) => ok += 1,
            Err(e) => {
                let e = e.to_string();
                assert!(e.contains(&format!("mutant-{i}.h5")), "{e}");
                assert!(!e.contains("panicked") && !e.contains("exit status"), "{e}");
                if e.contains("crashed") {
                    assert!(e.contains("HDF5 library crashed reading this file"), "{e}");
                    crashed += 1;
                }
                refused += 1;
            }
        }
        std::fs::remove_file(&mutant).unwrap();
    }
    eprintln!("300 mutants: {ok} read, {refused} refused ({crashed} HDF5 crashes contained)");
    assert!(refused > 100, "{refused}");
}
