//! `epicycle merge`: shard reports into one, as a single run over all the inputs makes it.

use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};

use super::Outcome;
use epicycle::fleet::journal::journal_path;
use epicycle::fleet::merge::ShardRows;
use epicycle::fleet::report::Format;
use epicycle::fleet::summary::{
    missing_shards, names_report, report_reference, summary_path, Summary,
};

#[derive(Args, Debug)]
pub struct MergeArgs {
    /// Shard reports (`diagnose --shard K/N --output ...`), all .json, all .csv or all .h5.
    #[arg(required = true, value_name = "SHARD")]
    pub shards: Vec<PathBuf>,
    /// The merged report, of the shards' format. When every shard has its summary beside it
    /// (SHARD.summary.json), the summaries are merged beside this one too.
    #[arg(long, value_name = "PATH")]
    pub output: PathBuf,
    /// Where to write the merged summary [default: OUTPUT_STEM.summary.json beside the
    /// merged report].
    #[arg(long, value_name = "PATH")]
    pub summary: Option<PathBuf>,
}

pub fn run(mut args: MergeArgs) -> Result<Outcome> {
    args.shards = without_summaries(&args.shards)?;
    let Some(format) = Format::from_path(&args.output).filter(|f| *f != Format::Table) else {
        bail!(
            "cannot tell the report format of {}: use .json, .csv or .h5",
            args.output.display()
        );
    };
    super::check_output_folder(&args.output, "the merged report")?;
    let summary_file = args
        .summary
        .clone()
        .unwrap_or_else(|| summary_path(&args.output));
    super::check_output_folder(&summary_file, "the merged summary")?;
    super::check_distinct_outputs(
        (&args.output, "the merged report"),
        (&summary_file, "the merged summary"),
    )?;
    // The merge reads the shards and their summaries; its report and summary replace their
    // paths when written.
    let shard_summaries: Vec<PathBuf> = args.shards.iter().map(|s| summary_path(s)).collect();
    let read = || {
        args.shards
            .iter()
            .chain(&shard_summaries)
            .map(PathBuf::as_path)
    };
    super::check_not_an_input(&args.output, "the merged report", read())?;
    super::check_not_an_input(&summary_file, "the merged summary", read())?;
    // The merged report replaces no run's summary.
    epicycle::fleet::summary::check_not_a_summary(&args.output)?;
    for s in &args.shards {
        if Format::from_path(s) != Some(format) {
            bail!(
                "{} is not a {} report like {}: shards and output share one format",
                s.display(),
                match format {
                    Format::Json => "JSON",
                    Format::Csv => "CSV",
                    Format::Hdf5 => "HDF5",
                    Format::Table => "table",
                },
                args.output.display()
            );
        }
    }
    // A shard whose run was interrupted has its journal beside it; its report, if any, is an
    // earlier run's, over other inputs perhaps.
    for s in &args.shards {
        let journal = journal_path(s);
        if journal.exists() {
            bail!(
                "shard {} did not finish: {} is beside it, the journal of an interrupted run \
                 of that report (the report there, if any, is an earlier run's): finish that \
                 run (the same command with --resume), or delete the journal if it is \
                 abandoned",
                s.display(),
                journal.display()
            );
        }
    }
    // Every summary there is read first, and checked against its shard's rows before the
    // merge writes anything.
    let mut summaries: Vec<Option<Summary>> = Vec::new();
    for p in &shard_summaries {
        summaries.push(if p.exists() {
            Some(Summary::read(p)?)
        } else {
            None
        });
    }
    // Said before the merge: the merged summary replaces no other report's summary nor a
    // report (`all.csv` and `all.json` share `all.summary.json`).
    if summaries.iter().all(Option::is_some) {
        epicycle::fleet::summary::check_replaceable(
            &summary_file,
            Some(&args.output),
            "--summary",
        )?;
    }
    let shards: Vec<&Path> = args.shards.iter().map(|p| p.as_path()).collect();
    let check = |shard: &Path, rows: &ShardRows| -> epicycle::error::Result<()> {
        let i = shards
            .iter()
            .position(|s| *s == shard)
            .expect("a shard given");
        let Some(summary) = &summaries[i] else {
            return Ok(());
        };
        // A summary recording its report names this shard (older ones record none).
        let describes = match &summary.report {
            Some(r) if !names_report(&shard_summaries[i], r, shard) => {
                Err(format!("it is the summary of {r}"))
            }
            _ => summary.check_describes(rows),
        };
        describes.map_err(|what| {
            epicycle::error::Error::archive(
                &shard_summaries[i],
                format!(
                    "does not describe the shard report {} beside it: {what}; the run was \
                     stopped between writing the two, or one was replaced: rerun that shard, \
                     or delete the summary to merge without summaries",
                    shard.display()
                ),
            )
        })
    };
    let n = epicycle::fleet::merge::merge_reports_checked(&shards, &args.output, format, &check)?;
    eprintln!(
        "epicycle: merged {n} rows from {} shards into {}",
        shards.len(),
        args.output.display()
    );
    if summaries.iter().all(Option::is_some) {
        let summaries: Vec<Summary> = summaries.into_iter().flatten().collect();
        let missing = missing_shards(&summaries);
        if !missing.is_empty() {
            eprintln!(
                "epicycle: warning: shard{} {} of the run not given: the merged report lacks \
                 their inputs",
                if missing.len() == 1 { "" } else { "s" },
                missing.join(", ")
            );
        }
        let mut merged = Summary::of(summaries.into_iter().flat_map(|s| s.files).collect());
        let path = summary_file;
        merged.report = Some(report_reference(&path, &args.output));
        merged.write(&path)?;
        eprintln!("epicycle: wrote {}", path.display());
    }
    // The merge itself succeeded; failed records are in the report.
    Ok(Outcome::Clean)
}

/// The shards less the summaries among them: `merge out/shard-*.json` (the recipe of
/// docs/fleet.md) also matches the `shard-K.summary.json` beside each shard. A summary of a
/// shard that is given is left out with a note (it is merged beside the report); any other
/// is refused, as it is not a report.
fn without_summaries(shards: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let is_summary = |p: &Path| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with(".summary.json"))
    };
    let mut kept = Vec::new();
    for p in shards {
        if !is_summary(p) {
            kept.push(p.clone());
            continue;
        }
        match shards
            .iter()
            .find(|s| !is_summary(s) && summary_path(s) == *p)
        {
            Some(shard) => eprintln!(
                "epicycle: note: leaving out {}: the summary of shard {}, merged beside the \
                 report",
                p.display(),
                shard.display()
            ),
            None => bail!(
                "{} is a run's summary, not a shard report: give the shard reports, and their \
                 summaries are merged beside them",
                p.display()
            ),
        }
    }
    if kept.is_empty() {
        bail!("no shard reports given, only summaries");
    }
    Ok(kept)
}
