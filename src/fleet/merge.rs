//! `epicycle merge`: shard reports into the report one run over all the inputs makes. Rows are
//! put in the canonical order (file as text, then record) and copied verbatim; a (file,
//! record) pair found in two shards is an error. HDF5 shards must carry the same parameters.

use hdf5::types::VarLenUnicode;
use std::path::Path;

use crate::error::{Error, Result};
use crate::fleet::archive::{write_table, AttrValue, Column};
use crate::fleet::atomic::write_atomically_with;
use crate::fleet::report::{columns, Format, CSV_HEADER};

type Key = (String, Option<usize>);

/// The rows of one shard report per input file (its whole-file row included).
pub type ShardRows = std::collections::BTreeMap<String, usize>;

/// Merges `shards` (all of `format`) into `output`; returns the row count.
pub fn merge_reports(shards: &[&Path], output: &Path, format: Format) -> Result<usize> {
    merge_reports_checked(shards, output, format, &|_, _| Ok(()))
}

/// [`merge_reports`], with `check` called on every shard's rows per file once all are read
/// and before anything is written (e.g. against the shard's summary): its error stops the
/// merge.
pub fn merge_reports_checked(
    shards: &[&Path],
    output: &Path,
    format: Format,
    check: &dyn Fn(&Path, &ShardRows) -> Result<()>,
) -> Result<usize> {
    match format {
        Format::Json | Format::Csv => merge_text(shards, output, format, check),
        Format::Hdf5 => merge_h5(shards, output, check),
        Format::Table => Err(Error::archive(
            output,
            "a table report cannot be merged: use .json, .csv or .h5",
        )),
    }
}

fn check_unique(rows: &[(Key, &Path)]) -> Result<()> {
    for w in rows.windows(2) {
        if w[0].0 == w[1].0 {
            let (file, record) = &w[0].0;
            return Err(Error::archive(
                w[1].1,
                format!(
                    "{file} {} is also in {}: shards overlap",
                    record.map_or("(whole file)".into(), |r| format!("record {r}")),
                    w[0].1.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Calls `check` on each shard's rows per file, from the merged `keys`.
fn check_shards(
    shards: &[&Path],
    keys: &[(Key, &Path)],
    check: &dyn Fn(&Path, &ShardRows) -> Result<()>,
) -> Result<()> {
    let mut per: std::collections::BTreeMap<&Path, ShardRows> =
        shards.iter().map(|&s| (s, ShardRows::new())).collect();
    for ((file, _), owner) in keys {
        if let Some(rows) = per.get_mut(owner) {
            *rows.entry(file.clone()).or_default() += 1;
        }
    }
    for &shard in shards {
        check(shard, &per[shard])?;
    }
    Ok(())
}

fn merge_text(
    shards: &[&Path],
    output: &Path,
    format: Format,
    check: &dyn Fn(&Path, &ShardRows) -> Result<()>,
) -> Result<usize> {
    let mut rows: Vec<(Key, &Path, String)> = Vec::new();
    for &shard in shards {
        let text = crate::error::read_text_file(shard)?;
        let bad = |n: usize, reason: String| Error::archive(shard, format!("line {n}: {reason}"));
        if format == Format::Json {
            // Split at LF only: `lines()` also drops a CR before it, and rows are copied
            // byte for byte.
            for (n, line) in text
                .split_terminator('\n')
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let key = json_key(line).map_err(|r| bad(n + 1, r))?;
                rows.push((key, shard, line.to_string()));
            }
        } else {
            // The writer ends every row with a newline: without one the last row may be cut
            // inside its last field and still look whole.
            if !text.is_empty() && !text.ends_with('\n') {
                return Err(bad(
                    text.split_terminator('\n').count(),
                    "ends without a newline: the shard is cut off (torn)".into(),
                ));
            }
            let mut records = csv_records(&text);
            match records.next() {
                Some(h) if h.1 == CSV_HEADER => {}
                _ => return Err(bad(1, "not an epicycle CSV report (header differs)".into())),
            }
            for (n, raw) in records.filter(|(_, r)| !r.is_empty()) {
                let key = csv_key(&raw).map_err(|r| bad(n, r))?;
                rows.push((key, shard, raw));
            }
        }
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    let keys: Vec<(Key, &Path)> = rows.iter().map(|r| (r.0.clone(), r.1)).collect();
    check_unique(&keys)?;
    check_shards(shards, &keys, check)?;
    write_atomically_with(output, |w| {
        if format == Format::Csv {
            writeln!(w, "{CSV_HEADER}")?;
        }
        for (_, _, line) in &rows {
            writeln!(w, "{line}")?;
        }
        Ok(())
    })?;
    Ok(rows.len())
}

/// What every diagnosed JSON row holds (report::json_row); a failed one holds `error`.
const DIAGNOSIS_KEYS: [&str; 4] = ["refined_rpm", "alr", "location", "severity"];

/// The key of one JSON row, once it has the shape the report writer gives rows.
fn json_key(line: &str) -> std::result::Result<Key, String> {
    use serde_json::Value;
    let v: Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    let Some(m) = v.as_object() else {
        return Err("not a JSON object".into());
    };
    let file = match m.get("file") {
        Some(Value::String(f)) if !f.is_empty() => f.clone(),
        _ => return Err("no `file` (a non-empty string)".into()),
    };
    let record = match m.get("record") {
        None | Some(Value::Null) => None,
        Some(r) => Some(
            r.as_u64()
                .and_then(|r| usize::try_from(r).ok())
                .ok_or_else(|| format!("`record` is {r}, not a record index"))?,
        ),
    };
    let error = match m.get("error") {
        None | Some(Value::Null) => false,
        Some(Value::String(e)) if !e.is_empty() => true,
        Some(e) => return Err(format!("`error` is {e}, not a message")),
    };
    let has = |k: &&str| m.get(*k).is_some_and(|x| !x.is_null());
    let missing = DIAGNOSIS_KEYS.iter().find(|k| !has(k));
    let any = DIAGNOSIS_KEYS.iter().any(has);
    row_content(record, any.then_some(missing.copied()), error)?;
    if any {
        let text = |k: &str| m.get(k).and_then(Value::as_str);
        check_verdict(
            text("location").ok_or("`location` is not a string")?,
            text("severity").ok_or("`severity` is not a string")?,
        )?;
        check_speed(m.get("refined_rpm").and_then(Value::as_f64))?;
        let alr_ok = m.get("alr").and_then(Value::as_object).is_some_and(|a| {
            a.values()
                .all(|v| v.is_null() || v.as_f64().is_some_and(|x| x >= 0.0))
        });
        if !alr_ok {
            return Err("`alr` is not an object of ALRs (numbers ≥ 0)".into());
        }
    }
    Ok((file, record))
}

/// A diagnosis's location and severity are among those the decision gives.
fn check_verdict(location: &str, severity: &str) -> std::result::Result<(), String> {
    use crate::method::indicator::{Location, Severity};
    use serde_json::Value;
    let named = |s: &str| Value::String(s.to_string());
    if serde_json::from_value::<Location>(named(location)).is_err() {
        return Err(format!(
            "location `{location}` is not one the diagnosis gives"
        ));
    }
    if serde_json::from_value::<Severity>(named(severity)).is_err() {
        return Err(format!(
            "severity `{severity}` is not one the diagnosis gives"
        ));
    }
    Ok(())
}

/// A diagnosis's refined speed is a speed.
fn check_speed(rpm: Option<f64>) -> std::result::Result<(), String> {
    match rpm {
        Some(r) if r.is_finite() && r > 0.0 => Ok(()),
        _ => Err("`refined_rpm` is not a positive number".into()),
    }
}

/// A row is a diagnosis of a record or an error: `diagnosis` is None when the row has no
/// diagnosis field, Some(the field missing) when it has some.
fn row_content(
    record: Option<usize>,
    diagnosis: Option<Option<&str>>,
    error: bool,
) -> std::result::Result<(), String> {
    match (diagnosis, error) {
        (None, false) => Err("neither a diagnosis nor an `error`".into()),
        (Some(_), true) => Err("both a diagnosis and an `error`".into()),
        (Some(Some(k)), false) => Err(format!("a diagnosis without `{k}`")),
        (Some(None), false) if record.is_none() => {
            Err("a diagnosis with no record (only a whole-file error has none)".into())
        }
        _ => Ok(()),
    }
}

/// The key of one CSV record, once it has the header's fields and a diagnosis or an error.
fn csv_key(raw: &str) -> std::result::Result<Key, String> {
    let fields = csv_fields(raw)?;
    let header: Vec<&str> = CSV_HEADER.split(',').collect();
    if fields.len() != header.len() {
        return Err(format!(
            "{} fields, the header has {}",
            fields.len(),
            header.len()
        ));
    }
    let field = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .map_or("", |i| fields[i].as_str())
    };
    let file = field("file");
    if file.is_empty() {
        return Err("no file".into());
    }
    let record = match field("record") {
        "" => None,
        r => Some(
            r.parse::<usize>()
                .ok()
                .filter(|_| r.bytes().all(|b| b.is_ascii_digit()))
                .ok_or_else(|| format!("record `{r}` is not a record index"))?,
        ),
    };
    let diagnosis = (!field("location").is_empty()).then_some(None);
    row_content(record, diagnosis, !field("error").is_empty())?;
    if diagnosis.is_some() {
        check_verdict(field("location"), field("severity"))?;
        check_speed(field("refined_rpm").parse::<f64>().ok())?;
    }
    Ok((file.to_string(), record))
}

/// CSV records (a quoted field may hold newlines), with the line each starts on. Split at LF
/// only, so that a CR (before a LF in a quoted field) is kept: `lines()` dropped it.
fn csv_records(text: &str) -> impl Iterator<Item = (usize, String)> + '_ {
    let mut lines = text.split_terminator('\n').enumerate();
    std::iter::from_fn(move || {
        let (n, first) = lines.next()?;
        let mut rec = first.to_string();
        while rec.matches('"').count() % 2 == 1 {
            let Some((_, more)) = lines.next() else { break };
            rec.push('\n');
            rec.push_str(more);
        }
        Some((n + 1, rec))
    })
}

/// The fields of one CSV record, unquoted; quoting as the report writer quotes (a field that
/// starts with a quote, quotes in it doubled) or an error.
fn csv_fields(rec: &str) -> std::result::Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut chars = rec.chars().peekable();
    loop {
        let mut field = String::new();
        let mut quoted = chars.peek() == Some(&'"');
        if quoted {
            chars.next();
        }
        let end = loop {
            match chars.next() {
                None if quoted => return Err("a quoted field is not closed".into()),
                Some('"') if quoted && chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                Some('"') if quoted => {
                    quoted = false;
                    match chars.peek() {
                        None | Some(',') => {}
                        Some(c) => return Err(format!("`{c}` after a quoted field")),
                    }
                }
                Some('"') => return Err("a quote inside an unquoted field".into()),
                Some(',') if !quoted => break false,
                None => break true,
                Some(c) => field.push(c),
            }
        };
        fields.push(field);
        if end {
            return Ok(fields);
        }
    }
}

/// The text of an HDF5 string, checked: the crate's `as_str` and `Display` assume UTF-8
/// without looking, and a file from elsewhere may hold any bytes.
fn utf8(s: &VarLenUnicode) -> std::result::Result<&str, std::str::Utf8Error> {
    std::str::from_utf8(s.as_bytes())
}

fn h5err(path: &Path) -> impl Fn(hdf5::Error) -> Error + '_ {
    move |e| Error::archive(path, format!("reading the report: {e}"))
}

fn read_attrs(group: &hdf5::Group, path: &Path) -> Result<Vec<(String, AttrValue)>> {
    let mut out = Vec::new();
    for name in group.attr_names().map_err(h5err(path))? {
        let a = group.attr(&name).map_err(h5err(path))?;
        use hdf5::types::TypeDescriptor as T;
        let desc = a
            .dtype()
            .and_then(|t| t.to_descriptor())
            .map_err(h5err(path))?;
        let value = match desc {
            T::VarLenUnicode | T::VarLenAscii | T::FixedUnicode(_) | T::FixedAscii(_) => {
                let s = a.read_scalar::<VarLenUnicode>().map_err(h5err(path))?;
                AttrValue::Str(
                    utf8(&s)
                        .map_err(|e| {
                            Error::archive(
                                path,
                                format!("attribute `{name}` of /report is not UTF-8 text ({e})"),
                            )
                        })?
                        .to_string(),
                )
            }
            T::Integer(_) | T::Unsigned(_) => {
                AttrValue::I64(a.read_scalar::<i64>().map_err(h5err(path))?)
            }
            _ if a.ndim() == 0 => AttrValue::F64(a.read_scalar::<f64>().map_err(h5err(path))?),
            _ => AttrValue::F64s(a.read_raw::<f64>().map_err(h5err(path))?),
        };
        out.push((name, value));
    }
    Ok(out)
}

fn same_attrs(a: &[(String, AttrValue)], b: &[(String, AttrValue)]) -> Option<String> {
    let get = |v: &[(String, AttrValue)], k: &str| {
        v.iter()
            .find(|(n, _)| n == k)
            .map(|(_, x)| format!("{x:?}"))
    };
    a.iter()
        .chain(b)
        .map(|(k, _)| k)
        .find(|k| get(a, k) != get(b, k))
        .cloned()
}

fn merge_h5(
    shards: &[&Path],
    output: &Path,
    check: &dyn Fn(&Path, &ShardRows) -> Result<()>,
) -> Result<usize> {
    // The schema (names and types, in order) is the report's own.
    let schema = columns(&[]);
    let mut cols: Vec<(String, Column)> = schema.clone();
    let mut attrs: Option<(Vec<(String, AttrValue)>, &Path)> = None;
    let mut owners: Vec<&Path> = Vec::new();
    for &shard in shards {
        crate::fleet::archive::check_regular_file(shard)?;
        let file = hdf5::File::open(shard).map_err(h5err(shard))?;
        let group = file.group("/report").map_err(h5err(shard))?;
        let these = read_attrs(&group, shard)?;
        match &attrs {
            None => attrs = Some((these, shard)),
            Some((first, first_path)) => {
                if let Some(k) = same_attrs(first, &these) {
                    return Err(Error::archive(
                        shard,
                        format!(
                            "parameter `{k}` differs from {}'s: shards of one run must share \
                             their parameters",
                            first_path.display()
                        ),
                    ));
                }
            }
        }
        let start = owners.len();
        let mut n = None;
        for ((name, col), (_, kind)) in cols.iter_mut().zip(&schema) {
            let ds = group.dataset(name).map_err(h5err(shard))?;
            check_column(&ds, name, kind, shard)?;
            let len = match (col, kind) {
                (Column::F64(v), Column::F64(_)) => {
                    let d = ds.read_raw::<f64>().map_err(h5err(shard))?;
                    v.extend(&d);
                    d.len()
                }
                (Column::I64(v), Column::I64(_)) => {
                    let d = ds.read_raw::<i64>().map_err(h5err(shard))?;
                    v.extend(&d);
                    d.len()
                }
                (Column::Str(v), _) => {
                    let d = ds.read_raw::<VarLenUnicode>().map_err(h5err(shard))?;
                    for (row, s) in d.iter().enumerate() {
                        let s = utf8(s).map_err(|e| {
                            Error::archive(
                                shard,
                                format!(
                                    "column `{name}`, row {row}: not UTF-8 text ({e}); not a \
                                     report epicycle wrote"
                                ),
                            )
                        })?;
                        v.push(s.to_string());
                    }
                    d.len()
                }
                _ => unreachable!("cols is a copy of the schema"),
            };
            if n.is_some_and(|n| n != len) {
                return Err(Error::archive(
                    shard,
                    format!("column `{name}` has {len} rows, the others differ"),
                ));
            }
            n = Some(len);
        }
        owners.extend(std::iter::repeat_n(shard, n.unwrap_or(0)));
        if let (Column::Str(files), Column::I64(records)) = (&cols[0].1, &cols[1].1) {
            check_h5_keys(&files[start..], &records[start..], shard)?;
        }
    }
    let (Column::Str(files), Column::I64(records)) = (&cols[0].1, &cols[1].1) else {
        unreachable!("the report starts with file and record");
    };
    let key = |i: usize| -> Key {
        (
            files[i].clone(),
            (records[i] >= 0).then_some(records[i] as usize),
        )
    };
    let mut order: Vec<usize> = (0..owners.len()).collect();
    order.sort_by_key(|&i| key(i));
    let keys: Vec<(Key, &Path)> = order.iter().map(|&i| (key(i), owners[i])).collect();
    check_unique(&keys)?;
    check_shards(shards, &keys, check)?;
    let sorted: Vec<(String, Column)> = cols
        .into_iter()
        .map(|(name, c)| {
            let c = match c {
                Column::F64(v) => Column::F64(order.iter().map(|&i| v[i]).collect()),
                Column::I64(v) => Column::I64(order.iter().map(|&i| v[i]).collect()),
                Column::Str(v) => Column::Str(order.iter().map(|&i| v[i].clone()).collect()),
            };
            (name, c)
        })
        .collect();
    let attrs = attrs.map(|a| a.0).unwrap_or_default();
    // Through a link, its target is replaced and the link kept.
    let target = crate::fleet::atomic::output_target(output)?;
    crate::fleet::atomic::remove_stale_temporaries(&target);
    write_table(&target, "/report", &sorted, &attrs)?;
    Ok(order.len())
}

/// A column has the shape and type the report writer gives it: one dimension, and floats,
/// integers or variable-length strings. Anything else was read by conversion (a record of
/// 3.5 as 3, a matrix by rows) or failed without naming the column.
fn check_column(ds: &hdf5::Dataset, name: &str, kind: &Column, shard: &Path) -> Result<()> {
    use hdf5::types::TypeDescriptor as T;
    let bad = |reason: String| {
        Error::archive(
            shard,
            format!("column `{name}` {reason}; not a report epicycle wrote"),
        )
    };
    if ds.ndim() != 1 {
        return Err(bad(format!("has {} dimensions, not 1", ds.ndim())));
    }
    let desc = ds
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(|e| bad(format!("has a type that cannot be read ({e})")))?;
    let what = match desc {
        T::Float(_) => "floats",
        T::Integer(_) | T::Unsigned(_) => "integers",
        T::VarLenUnicode | T::VarLenAscii => "variable-length strings",
        T::FixedAscii(_) | T::FixedUnicode(_) => "fixed-length strings",
        _ => "values of another type",
    };
    let want = match kind {
        Column::F64(_) => "floats",
        Column::I64(_) => "integers",
        Column::Str(_) => "variable-length strings",
    };
    if what == want {
        return Ok(());
    }
    Err(bad(format!("holds {what}, not {want}")))
}

/// Each row names a file, and a record index or -1 (the whole file), as the writer does.
fn check_h5_keys(files: &[String], records: &[i64], shard: &Path) -> Result<()> {
    for (row, (file, &record)) in files.iter().zip(records).enumerate() {
        let reason = if file.is_empty() {
            "no file".to_string()
        } else if record < -1 {
            format!("record {record} is not a record index (nor -1, a whole file)")
        } else {
            continue;
        };
        return Err(Error::archive(shard, format!("row {row}: {reason}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::fleet::record::RecordOutcome;
    use crate::fleet::report::{csv_row, json_row};

    fn failed(file: &str, record: usize) -> RecordOutcome {
        RecordOutcome {
            file: file.into(),
            record: Some(record),
            id: Some(format!("id{record}")),
            label: None,
            input_rpm: Some(900.0),
            // A message the CSV writer must quote: a comma, quotes, a newline.
            result: Err(Error::record(file, record, "bad, \"very\"\nbad")),
        }
    }

    fn csv(rows: &[RecordOutcome]) -> String {
        let mut s = format!("{CSV_HEADER}\n");
        rows.iter().for_each(|r| s += &format!("{}\n", csv_row(r)));
        s
    }

    /// Merges `a` (the shard under test) with a good shard; the error, if any.
    fn merge_with(
        dir: &Path,
        ext: &str,
        a: &str,
        good: &str,
    ) -> std::result::Result<usize, String> {
        let (pa, pb) = (dir.join(format!("a.{ext}")), dir.join(format!("b.{ext}")));
        let out = dir.join(format!("m.{ext}"));
        std::fs::write(&pa, a).unwrap();
        std::fs::write(&pb, good).unwrap();
        let format = Format::from_path(&out).unwrap();
        let r = merge_reports(&[&pa, &pb], &out, format).map_err(|e| e.to_string());
        match r {
            Ok(_) => std::fs::remove_file(&out).unwrap(),
            Err(_) => assert!(!out.exists(), "no output on an error"),
        }
        r
    }

    #[test]
    fn csv_shards_torn_or_malformed_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let good = csv(&[failed("b.h5", 0), failed("b.h5", 1)]);
        let a = csv(&[failed("a.h5", 0), failed("a.h5", 1)]);
        assert_eq!(merge_with(dir.path(), "csv", &a, &good), Ok(4));
        let cases = [
            // Cut inside the last row, and inside a quoted field.
            (
                a[..a.len() - 20].to_string(),
                "line 5: ends without a newline",
            ),
            (
                a[..a.rfind("\nbad").unwrap()].to_string() + "\n",
                "line 4: a quoted field is not closed",
            ),
            // Cut at a comma, the rest lost: fewer fields, newline and all.
            (
                format!("{CSV_HEADER}\na.h5,0,id0,,900\n"),
                "line 2: 5 fields, the header has 58",
            ),
            (a.replacen("\n", "\na,b,c\n", 1), "line 2: 3 fields"),
            (
                a.replacen("a.h5,0,", "a.h5,x,", 1),
                "line 2: record `x` is not",
            ),
            (
                a.replacen("a.h5,0,", "a.h5,-5,", 1),
                "line 2: record `-5` is not",
            ),
            (
                a.replacen("a.h5,0,", "a.h5,+0,", 1),
                "line 2: record `+0` is not",
            ),
            (a.replacen("a.h5,0,", ",0,", 1), "line 2: no file"),
            (
                a.replacen("a.h5,0,id0", "a.h5,0,i\"d0", 1),
                "line 2: a quote inside",
            ),
            (
                a.replacen("bad\",", "bad\"x,", 1),
                "line 2: `x` after a quoted field",
            ),
            (
                a.replacen("\"a.h5: record 0: bad, \"\"very\"\"\nbad\"", "", 1),
                "line 2: neither a diagnosis nor an `error`",
            ),
        ];
        for (text, want) in cases {
            let e = merge_with(dir.path(), "csv", &text, &good).unwrap_err();
            assert!(e.contains("a.csv: ") && e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn json_rows_without_content_or_record_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let good = format!("{}\n", json_row(&failed("b.h5", 0)));
        let row = json_row(&failed("a.h5", 0)).to_string();
        let diagnosed = r#"{"file":"a.h5","record":1,"refined_rpm":900.1,"alr":{},"location":"healthy","severity":"none"}"#;
        let whole = r#"{"file":"a.h5","record":null,"error":"a.h5: not HDF5"}"#;
        let ok = format!("{row}\n{diagnosed}\n{whole}\n");
        assert_eq!(merge_with(dir.path(), "json", &ok, &good), Ok(4));
        let cases = [
            (
                r#"{"file":"x","record":0}"#.to_string(),
                "neither a diagnosis nor an `error`",
            ),
            (
                row.replace(r#""record":0"#, r#""record":-5"#),
                "`record` is -5, not a record index",
            ),
            (
                row.replace(r#""record":0"#, r#""record":1.5"#),
                "`record` is 1.5",
            ),
            (
                row.replace(r#""record":0"#, r#""record":"0""#),
                "`record` is \"0\"",
            ),
            (row.replace(r#""file":"a.h5""#, r#""file":"""#), "no `file`"),
            (
                row.replace(r#""error":"#, r#""error":7,"x":"#),
                "`error` is 7",
            ),
            (
                diagnosed.replace(r#""record":1"#, r#""record":null"#),
                "a diagnosis with no record",
            ),
            (
                diagnosed.replace(r#","severity":"none""#, ""),
                "a diagnosis without `severity`",
            ),
            (
                diagnosed.replacen("{", r#"{"error":"e","#, 1),
                "both a diagnosis and an `error`",
            ),
            ("[1]".to_string(), "not a JSON object"),
        ];
        for (line, want) in cases {
            let e = merge_with(dir.path(), "json", &format!("{row}\n{line}\n"), &good).unwrap_err();
            assert!(
                e.contains("a.json: line 2: ") && e.contains(want),
                "{want}: {e}"
            );
        }
    }

    /// A string that is not UTF-8 in an .h5 shard is refused, naming the column and row; it
    /// was read unchecked, and the merge panicked.
    #[test]
    fn h5_strings_not_utf8_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (bad, good) = (dir.path().join("a.h5"), dir.path().join("b.h5"));
        let mut row = failed("a.h5", 0);
        row.id = Some("QZmarkerQZ".into());
        let params = [("mode".to_string(), AttrValue::Str("QZattrQZ".into()))];
        write_table(&bad, "/report", &columns(&[row]), &params).unwrap();
        write_table(&good, "/report", &columns(&[failed("b.h5", 0)]), &params).unwrap();
        let out = dir.path().join("m.h5");
        assert_eq!(
            merge_reports(&[&bad, &good], &out, Format::Hdf5).unwrap(),
            2
        );
        std::fs::remove_file(&out).unwrap();
        // The strings' bytes are stored as they are: patch two of them.
        let patch = |path: &Path, what: &[u8]| {
            let mut bytes = std::fs::read(path).unwrap();
            let at = bytes.windows(what.len()).position(|w| w == what).unwrap();
            bytes[at..at + 2].copy_from_slice(b"\xff\xfe");
            std::fs::write(path, bytes).unwrap();
        };
        patch(&bad, b"QZmarkerQZ");
        let e = merge_reports(&[&good, &bad], &out, Format::Hdf5)
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.h5: column `id`, row 0: not UTF-8"), "{e}");
        assert!(!out.exists());
        patch(&good, b"QZattrQZ");
        let e = merge_reports(&[&good, &bad], &out, Format::Hdf5)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("b.h5: attribute `mode` of /report is not UTF-8"),
            "{e}"
        );
        assert!(!out.exists());
    }

    #[test]
    fn h5_records_below_minus_one_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (bad, good) = (dir.path().join("a.h5"), dir.path().join("b.h5"));
        let mut cols = columns(&[failed("a.h5", 0), failed("a.h5", 1)]);
        cols[1].1 = Column::I64(vec![0, -5]);
        write_table(&bad, "/report", &cols, &[]).unwrap();
        write_table(&good, "/report", &columns(&[failed("b.h5", 0)]), &[]).unwrap();
        let out = dir.path().join("m.h5");
        let e = merge_reports(&[&good, &bad], &out, Format::Hdf5)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("a.h5: row 1: record -5 is not a record index"),
            "{e}"
        );
        assert!(!out.exists());
    }

    /// A column of another shape or type than the writer's is refused, naming it: a record
    /// of 3.5 was read as 3, a matrix by rows, and fixed-length strings failed without the
    /// column's name.
    #[test]
    fn h5_columns_of_another_shape_or_type_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let good = dir.path().join("b.h5");
        write_table(&good, "/report", &columns(&[failed("b.h5", 0)]), &[]).unwrap();
        let out = dir.path().join("m.h5");
        type Replace = fn(&hdf5::Group, &str);
        let cases: [(&str, Replace, &str); 3] = [
            (
                "record",
                |g, name| {
                    g.new_dataset_builder()
                        .with_data(&[3.5f64])
                        .create(name)
                        .unwrap();
                },
                "column `record` holds floats, not integers",
            ),
            (
                "input_rpm",
                |g, name| {
                    g.new_dataset_builder()
                        .with_data(&ndarray::arr2(&[[900.0f64]]))
                        .create(name)
                        .unwrap();
                },
                "column `input_rpm` has 2 dimensions, not 1",
            ),
            (
                "id",
                |g, name| {
                    let s = hdf5::types::FixedAscii::<8>::from_ascii("id0").unwrap();
                    g.new_dataset_builder()
                        .with_data(&[s])
                        .create(name)
                        .unwrap();
                },
                "column `id` holds fixed-length strings, not variable-length strings",
            ),
        ];
        for (name, replace, want) in cases {
            let bad = dir.path().join("a.h5");
            write_table(&bad, "/report", &columns(&[failed("a.h5", 0)]), &[]).unwrap();
            {
                let file = hdf5::File::open_rw(&bad).unwrap();
                let group = file.group("/report").unwrap();
                group.unlink(name).unwrap();
                replace(&group, name);
            }
            let e = merge_reports(&[&good, &bad], &out, Format::Hdf5)
                .unwrap_err()
                .to_string();
            assert!(e.contains("a.h5: ") && e.contains(want), "{want}: {e}");
            assert!(!out.exists());
        }
    }

    /// A diagnosis's location and severity are the decision's own, and its speed and ALRs
    /// numbers: `"location": "moon"` merged.
    #[test]
    fn verdicts_the_diagnosis_never_gives_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let good = format!("{}\n", json_row(&failed("b.h5", 0)));
        let diagnosed = r#"{"file":"a.h5","record":1,"refined_rpm":900.1,"alr":{"ring":0.5,"sun":null},"location":"ring or sun","severity":"moderate"}"#;
        assert_eq!(
            merge_with(dir.path(), "json", &format!("{diagnosed}\n"), &good),
            Ok(2)
        );
        let cases = [
            (
                diagnosed.replace("ring or sun", "moon"),
                "location `moon` is not one",
            ),
            (
                diagnosed.replace("moderate", "dire"),
                "severity `dire` is not one",
            ),
            (
                diagnosed.replace(r#""severity":"moderate""#, r#""severity":3"#),
                "`severity` is not a string",
            ),
            (
                diagnosed.replace("900.1", "-900"),
                "`refined_rpm` is not a positive number",
            ),
            (
                diagnosed.replace("900.1", r#""fast""#),
                "`refined_rpm` is not a positive number",
            ),
            (
                diagnosed.replace("0.5", r#""big""#),
                "`alr` is not an object of ALRs",
            ),
            (
                diagnosed.replace(r#"{"ring":0.5,"sun":null}"#, "[]"),
                "`alr` is not an object of ALRs",
            ),
        ];
        for (line, want) in cases {
            let e = merge_with(dir.path(), "json", &format!("{line}\n"), &good).unwrap_err();
            assert!(
                e.contains("a.json: line 1: ") && e.contains(want),
                "{want}: {e}"
            );
        }
        // The CSV's verdict columns, from a real row.
        let bgood = csv(&[failed("b.h5", 0)]);
        let header: Vec<&str> = CSV_HEADER.split(',').collect();
        let at = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let row = |location: &str, severity: &str, rpm: &str| {
            let mut f = vec![String::new(); header.len()];
            f[at("file")] = "a.h5".into();
            f[at("record")] = "0".into();
            f[at("location")] = location.into();
            f[at("severity")] = severity.into();
            f[at("refined_rpm")] = rpm.into();
            format!("{CSV_HEADER}\n{}\n", f.join(","))
        };
        assert_eq!(
            merge_with(dir.path(), "csv", &row("planet", "severe", "913.2"), &bgood),
            Ok(2)
        );
        for (text, want) in [
            (row("moon", "severe", "913.2"), "line 2: location `moon`"),
            (row("planet", "dire", "913.2"), "line 2: severity `dire`"),
            (row("planet", "severe", "x"), "line 2: `refined_rpm` is not"),
        ] {
            let e = merge_with(dir.path(), "csv", &text, &bgood).unwrap_err();
            assert!(e.contains("a.csv: ") && e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn csv_fields_unquote() {
        let recs: Vec<(usize, String)> = csv_records("h\n\"a,b\",1,\"x\"\"y\nz\"\nc,2\n").collect();
        assert_eq!(recs.len(), 3);
        assert_eq!(csv_fields(&recs[1].1).unwrap(), ["a,b", "1", "x\"y\nz"]);
        assert_eq!(csv_fields(&recs[2].1).unwrap(), ["c", "2"]);
        // A CR before a LF, in a quoted field and in a file name, is the field's.
        let recs: Vec<(usize, String)> = csv_records("h\n\"a\r\nb\",\"x\r\ny\"\n").collect();
        assert_eq!(recs.len(), 2);
        assert_eq!(csv_fields(&recs[1].1).unwrap(), ["a\r\nb", "x\r\ny"]);
    }
}
