//! What `calibrate --keep`, `study --output` and `diagnose --plot` write: nothing of the
//! user's is written over, and what they say they wrote is what is on disk.

use crate::common;

use common::{epicycle, stderr};
use std::path::Path;

/// The names of the files in `dir`, sorted.
fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// `calibrate --keep DIR` at the shortest settings (one location, 0.1 s records).
fn calibrate_into(keep: &Path) -> std::process::Output {
    epicycle(&[
        "calibrate",
        "--backend",
        "cpu",
        "--duration",
        "0.1",
        "--sample-rate",
        "12000",
        "--locations",
        "ring",
        "--keep",
        keep.to_str().unwrap(),
    ])
}

/// A `--keep` folder that already holds a file calibrate writes (the user's own
/// `baseline.h5`) is refused before anything is simulated, naming the file, and the file is
/// left as it was. An empty folder is written into; run again, the same folder is refused,
/// naming every archive the first run wrote. A `--keep` that is a file is refused too.
#[test]
fn calibrate_refuses_a_keep_folder_holding_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let keep = dir.path().join("keep");
    std::fs::create_dir(&keep).unwrap();
    std::fs::write(keep.join("baseline.h5"), b"the user's baseline").unwrap();
    let o = calibrate_into(&keep);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!(
            "{}: it already holds baseline.h5,",
            keep.display()
        )),
        "{err}"
    );
    assert!(
        err.contains("choose an empty or new folder for --keep"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(keep.join("baseline.h5")).unwrap(),
        b"the user's baseline"
    );
    assert_eq!(names_in(&keep), ["baseline.h5"]);

    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let o = calibrate_into(&empty);
    let err = stderr(&o);
    assert!(!err.contains("cannot keep"), "{err}");
    let written = names_in(&empty);
    assert_eq!(
        written,
        ["baseline.h5", "healthy.h5", "ring-10.h5", "ring-40.h5"],
        "{err}"
    );
    let before: Vec<Vec<u8>> = written
        .iter()
        .map(|n| std::fs::read(empty.join(n)).unwrap())
        .collect();
    let o = calibrate_into(&empty);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!(
            "it already holds {}, which calibrate would overwrite",
            written.join(", ")
        )),
        "{err}"
    );
    for (n, b) in written.iter().zip(&before) {
        assert_eq!(&std::fs::read(empty.join(n)).unwrap(), b, "{n} changed");
    }

    let file = dir.path().join("notes.txt");
    std::fs::write(&file, b"notes").unwrap();
    let o = calibrate_into(&file);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("it is a file, not a folder"), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), b"notes");
}

/// `diagnose --plot` over `inputs` against `baseline`, one record per file: its stderr, or
/// None (after reporting the missing font) when figures cannot be drawn here.
fn plot(inputs: &[&Path], baseline: &Path, figs: &Path) -> Option<String> {
    let mut args = vec![
        "diagnose",
        "--backend",
        "cpu",
        "--quiet",
        "--format",
        "json",
    ];
    args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
    args.extend([
        "--baseline",
        baseline.to_str().unwrap(),
        "--plot",
        figs.to_str().unwrap(),
        "--plot-records",
        "1",
    ]);
    let o = epicycle(&args);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    if err.contains("no usable font") {
        common::missing("fonts", &err);
        return None;
    }
    Some(err)
}

/// Two inputs with the same file stem in different folders (`a/fleet.h5`, `b/fleet.h5`) get
/// their own figures, named `FOLDER-STEM-r…`, and the count printed is the files on disk.
/// `study --output DIR` refuses a folder holding a file of one of its archives' names (an
/// earlier study's folder, with its study.md, is written again: see the unit test), before
/// anything is simulated, and leaves the file as it was.
#[test]
fn study_refuses_a_users_folder_holding_its_archives_names() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("sun-40.h5"), b"the user's").unwrap();
    let o = epicycle(&[
        "study",
        "paper",
        "--backend",
        "cpu",
        "--output",
        out.to_str().unwrap(),
        "--duration",
        "0.3",
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("already holds sun-40.h5, which the study would write over"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("sun-40.h5")).unwrap(), b"the user's");
    assert_eq!(names_in(&out), ["sun-40.h5"]);
}

#[test]
fn plot_gives_inputs_sharing_a_stem_their_own_figures() {
    let (fleet, base) = common::paper_box();
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for d in [&a, &b] {
        std::fs::create_dir(d).unwrap();
        std::fs::copy(&fleet, d.join("fleet.h5")).unwrap();
    }
    let figs = dir.path().join("figs");
    let Some(err) = plot(&[&a.join("fleet.h5"), &b.join("fleet.h5")], &base, &figs) else {
        return;
    };
    let names = names_in(&figs);
    // Fig 2, and Fig 9 and three Fig 10s per input record, each as SVG and PNG.
    assert_eq!(names.len(), 2 + 2 * 2 * 4, "{names:?}");
    assert!(
        err.contains(&format!(
            "wrote {} figure files to {}",
            names.len(),
            figs.display()
        )),
        "{err}"
    );
    for folder in ["a", "b"] {
        let svg = figs.join(format!("{folder}-fleet-r0-fig9-raw-spectrum.svg"));
        let text = std::fs::read_to_string(&svg)
            .unwrap_or_else(|e| panic!("{}: {e} (have {names:?})", svg.display()));
        assert!(text.contains(&format!("raw spectrum, {folder}-fleet-r0")));
    }
}

/// With a saved `.json` baseline, `--plot` draws Fig 2 (it needs only the plan) and says why
/// Figs 9 and 10 are not drawn.
#[test]
fn plot_with_a_saved_baseline_draws_fig2_and_says_why_not_the_rest() {
    let (fleet, base) = common::paper_box();
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("base.json");
    let o = epicycle(&[
        "baseline",
        "build",
        base.to_str().unwrap(),
        "--output",
        saved.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let figs = dir.path().join("figs");
    let Some(err) = plot(&[&fleet], &saved, &figs) else {
        return;
    };
    assert_eq!(
        names_in(&figs),
        ["fig2-predicted-spectra.png", "fig2-predicted-spectra.svg"]
    );
    assert!(
        err.contains(&format!(
            "warning: Figs 9 and 10 not drawn: they need the baseline's records, and {} is a \
             saved baseline",
            saved.display()
        )),
        "{err}"
    );
    assert!(err.contains("wrote 2 figure files"), "{err}");
}

/// `--plot-records` without `--plot` would be ignored: it is refused as a usage error.
#[test]
fn plot_records_without_plot_is_refused() {
    let (fleet, base) = common::paper_box();
    let o = common::diagnose_paths(&fleet, &base, &["--plot-records", "3"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("required arguments were not provided") && err.contains("--plot <DIR>"),
        "{err}"
    );
    assert!(common::stdout(&o).is_empty());
}
