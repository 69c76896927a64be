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

/// Merges `shards` (all of `format`) into `output`; returns the row count.
pub fn merge_reports(shards: &[&Path], output: &Path, format: Format) -> Result<usize> {
    match format {
        Format::Json | Format::Csv => merge_text(shards, output, format),
        Format::Hdf5 => merge_h5(shards, output),
        Format::Table => Err(Error::archive(
            output,
            "a table report cannot be merged: use .json, .csv or .h5",
        )),
    }
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        error: source,
    })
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

fn merge_text(shards: &[&Path], output: &Path, format: Format) -> Result<usize> {
    let mut rows: Vec<(Key, &Path, String)> = Vec::new();
    for &shard in shards {
        let text = read_text(shard)?;
        let bad = |n: usize, reason: String| Error::archive(shard, format!("line {n}: {reason}"));
        if format == Format::Json {
            for (n, line) in text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let v: serde_json::Value =
                    serde_json::from_str(line).map_err(|e| bad(n + 1, e.to_string()))?;
                let file = v["file"]
                    .as_str()
                    .ok_or_else(|| bad(n + 1, "no `file`".into()))?;
                let record = v["record"].as_u64().map(|r| r as usize);
                rows.push(((file.to_string(), record), shard, line.to_string()));
            }
        } else {
            let mut records = csv_records(&text);
            match records.next() {
                Some(h) if h.1 == CSV_HEADER => {}
                _ => return Err(bad(1, "not an epicycle CSV report (header differs)".into())),
            }
            for (_, raw) in records {
                let fields = csv_fields(&raw);
                let file = fields.first().cloned().unwrap_or_default();
                let record = fields.get(1).and_then(|r| r.parse().ok());
                rows.push(((file, record), shard, raw));
            }
        }
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    let keys: Vec<(Key, &Path)> = rows.iter().map(|r| (r.0.clone(), r.1)).collect();
    check_unique(&keys)?;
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

/// CSV records (a quoted field may hold newlines), with the line each starts on.
fn csv_records(text: &str) -> impl Iterator<Item = (usize, String)> + '_ {
    let mut lines = text.lines().enumerate();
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

/// The fields of one CSV record, unquoted.
fn csv_fields(rec: &str) -> Vec<String> {
    let mut fields = vec![String::new()];
    let mut quoted = false;
    let mut chars = rec.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                chars.next();
                fields.last_mut().unwrap().push('"');
            }
            '"' => quoted = !quoted,
            ',' if !quoted => fields.push(String::new()),
            c => fields.last_mut().unwrap().push(c),
        }
    }
    fields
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
                AttrValue::Str(
                    a.read_scalar::<VarLenUnicode>()
                        .map_err(h5err(path))?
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

fn merge_h5(shards: &[&Path], output: &Path) -> Result<usize> {
    // The schema (names and types, in order) is the report's own.
    let schema = columns(&[]);
    let mut cols: Vec<(String, Column)> = schema.clone();
    let mut attrs: Option<(Vec<(String, AttrValue)>, &Path)> = None;
    let mut owners: Vec<&Path> = Vec::new();
    for &shard in shards {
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
        let mut n = None;
        for ((name, col), (_, kind)) in cols.iter_mut().zip(&schema) {
            let ds = group.dataset(name).map_err(h5err(shard))?;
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
                    v.extend(d.iter().map(|s| s.as_str().to_string()));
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
    write_table(output, "/report", &sorted, &attrs)?;
    Ok(order.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_fields_unquote() {
        let recs: Vec<(usize, String)> = csv_records("h\n\"a,b\",1,\"x\"\"y\nz\"\nc,2\n").collect();
        assert_eq!(recs.len(), 3);
        assert_eq!(csv_fields(&recs[1].1), ["a,b", "1", "x\"y\nz"]);
        assert_eq!(csv_fields(&recs[2].1), ["c", "2"]);
    }
}
