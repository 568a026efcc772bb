//! Namespaced training and evaluation scalars, appended to `metrics.jsonl`
//! and `metrics.csv` in the run directory and flushed at every record.
//!
//! Names follow CleanRL's namespacing (`losses/critic`, `q/mean`, `alpha`,
//! `eval/return`, `eval/success`, `time/wall`). The CSV has a fixed column
//! set declared when the writer is created (`step` plus the given names), so
//! every row lines up and a name outside it is an error rather than a
//! silently dropped value; a row leaves the columns it has no value for
//! empty. The JSONL file has one object per record with only the values
//! recorded (non-finite values as `null`, which JSON cannot represent).

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::AgentError;
use crate::io::write_atomic;

/// Mean discounted return of an evaluation.
pub const EVAL_RETURN: &str = "eval/return";
/// Success rate of an evaluation.
pub const EVAL_SUCCESS: &str = "eval/success";
/// Mean episode length of an evaluation.
pub const EVAL_LENGTH: &str = "eval/length";
/// Best evaluation return so far.
pub const EVAL_BEST_RETURN: &str = "eval/best_return";
/// Seconds since the run started (summed over resumed segments).
pub const TIME_WALL: &str = "time/wall";
/// Updates per second since the previous record.
pub const TIME_UPDATES_PER_S: &str = "time/updates_per_s";

/// The evaluation and timing columns every training run records.
pub const RUN_COLUMNS: &[&str] = &[
    EVAL_RETURN,
    EVAL_SUCCESS,
    EVAL_LENGTH,
    EVAL_BEST_RETURN,
    TIME_WALL,
    TIME_UPDATES_PER_S,
];

/// The run directory's JSON-lines log of scalars, one object per record.
pub const JSONL_FILE: &str = "metrics.jsonl";
/// The run directory's CSV of scalars, one row per record.
pub const CSV_FILE: &str = "metrics.csv";
/// The CSV's first column: the update (or environment step) of the record.
pub const STEP_COLUMN: &str = "step";

/// Appends records to a run's `metrics.jsonl` and `metrics.csv`.
#[derive(Debug)]
pub struct MetricsWriter {
    jsonl: BufWriter<File>,
    csv: BufWriter<File>,
    csv_path: PathBuf,
    columns: Vec<String>,
}

impl MetricsWriter {
    /// Starts fresh metrics files in `run_dir` with the given columns
    /// (besides `step`), replacing any old ones.
    pub fn create(run_dir: &Path, columns: &[&str]) -> Result<Self, AgentError> {
        let columns: Vec<String> = columns.iter().map(|c| c.to_string()).collect();
        let (jsonl_path, csv_path) = (run_dir.join(JSONL_FILE), run_dir.join(CSV_FILE));
        write_atomic(&jsonl_path, b"")?;
        write_atomic(&csv_path, csv_header(&columns).as_bytes())?;
        Self::open(jsonl_path, csv_path, columns)
    }

    /// Reopens the metrics of a run resumed at update `step`: records after
    /// `step` (written after the checkpoint, and about to be redone) are
    /// dropped, and the CSV header must equal the given columns.
    pub fn resume(run_dir: &Path, columns: &[&str], step: u64) -> Result<Self, AgentError> {
        let columns: Vec<String> = columns.iter().map(|c| c.to_string()).collect();
        let (jsonl_path, csv_path) = (run_dir.join(JSONL_FILE), run_dir.join(CSV_FILE));
        let csv_lines = read_lines(&csv_path)?;
        let header = csv_header(&columns);
        if csv_lines.first().map(String::as_str) != Some(header.trim_end()) {
            return Err(AgentError::Corrupt {
                path: csv_path,
                message: format!("header is not `{}`", header.trim_end()),
            });
        }
        let mut kept_csv = header;
        for line in &csv_lines[1..] {
            if leading_step(line.split(',').next(), &csv_path)? <= step {
                kept_csv.push_str(line);
                kept_csv.push('\n');
            }
        }
        let mut kept_jsonl = String::new();
        for line in read_lines(&jsonl_path)? {
            let value: serde_json::Value =
                serde_json::from_str(&line).map_err(|e| AgentError::Json {
                    action: "parse a record of",
                    path: jsonl_path.clone(),
                    source: e,
                })?;
            let s = value.get("step").and_then(|s| s.as_u64());
            if leading_step(s.map(|s| s.to_string()).as_deref(), &jsonl_path)? <= step {
                kept_jsonl.push_str(&line);
                kept_jsonl.push('\n');
            }
        }
        write_atomic(&csv_path, kept_csv.as_bytes())?;
        write_atomic(&jsonl_path, kept_jsonl.as_bytes())?;
        Self::open(jsonl_path, csv_path, columns)
    }

    fn open(
        jsonl_path: PathBuf,
        csv_path: PathBuf,
        columns: Vec<String>,
    ) -> Result<Self, AgentError> {
        let append = |path: &Path| {
            OpenOptions::new()
                .append(true)
                .open(path)
                .map(BufWriter::new)
                .map_err(|e| AgentError::io("open for appending", path, e))
        };
        Ok(Self {
            jsonl: append(&jsonl_path)?,
            csv: append(&csv_path)?,
            csv_path,
            columns,
        })
    }

    /// The declared columns (besides `step`).
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Appends one record at update `step` and flushes both files.
    pub fn record(&mut self, step: u64, values: &[(&str, f64)]) -> Result<(), AgentError> {
        let mut by_name = BTreeMap::new();
        for &(name, value) in values {
            if !self.columns.iter().any(|c| c == name) {
                return Err(AgentError::UnknownMetric {
                    name: name.to_string(),
                    path: self.csv_path.clone(),
                    columns: self.columns.join(", "),
                });
            }
            by_name.insert(name, value);
        }
        let mut object = serde_json::Map::new();
        object.insert("step".into(), step.into());
        for &(name, value) in values {
            let json = serde_json::Number::from_f64(value)
                .map(serde_json::Value::Number)
                .unwrap_or(serde_json::Value::Null);
            object.insert(name.to_string(), json);
        }
        let mut row = step.to_string();
        for column in &self.columns {
            row.push(',');
            if let Some(value) = by_name.get(column.as_str()) {
                row.push_str(&value.to_string());
            }
        }
        let csv_path = self.csv_path.clone();
        let io = |e| AgentError::io("append to", &csv_path, e);
        writeln!(self.jsonl, "{}", serde_json::Value::Object(object)).map_err(io)?;
        self.jsonl.flush().map_err(io)?;
        writeln!(self.csv, "{row}").map_err(io)?;
        self.csv.flush().map_err(io)
    }
}

/// The `(step, eval/return)` pairs of a run's `metrics.csv`, by step: the
/// reading side of [`MetricsWriter`], through the same names. The last value
/// per step wins, so a resumed run (which rewrites the records after its
/// checkpoint) counts once; rows without an evaluation are skipped. A run
/// with no `metrics.csv` yet has an empty curve.
pub fn read_eval_curve(run_dir: &Path) -> Result<Vec<(u64, f64)>, AgentError> {
    let path = run_dir.join(CSV_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(AgentError::io("read", &path, e)),
    };
    let corrupt = |message: String| AgentError::Corrupt {
        path: path.clone(),
        message,
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).ok_or_else(|| {
            corrupt(format!(
                "no `{name}` column in the header `{}`",
                header.join(",")
            ))
        })
    };
    let (step_col, ret_col) = (col(STEP_COLUMN)?, col(EVAL_RETURN)?);
    let mut points = BTreeMap::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let Some(ret) = fields.get(ret_col).filter(|f| !f.is_empty()) else {
            continue;
        };
        let parse_err = || {
            corrupt(format!(
                "line {}: expected numbers in `{STEP_COLUMN}` and `{EVAL_RETURN}`, got `{line}`",
                i + 2
            ))
        };
        let step: u64 = fields
            .get(step_col)
            .and_then(|s| s.parse().ok())
            .ok_or_else(parse_err)?;
        let ret: f64 = ret.parse().map_err(|_| parse_err())?;
        points.insert(step, ret);
    }
    Ok(points.into_iter().collect())
}

fn csv_header(columns: &[String]) -> String {
    let mut header = String::from(STEP_COLUMN);
    for c in columns {
        header.push(',');
        header.push_str(c);
    }
    header.push('\n');
    header
}

fn read_lines(path: &Path) -> Result<Vec<String>, AgentError> {
    let file = File::open(path).map_err(|e| AgentError::io("open", path, e))?;
    BufReader::new(file)
        .lines()
        .filter(|l| !matches!(l, Ok(s) if s.is_empty()))
        .collect::<Result<_, _>>()
        .map_err(|e| AgentError::io("read", path, e))
}

fn leading_step(field: Option<&str>, path: &Path) -> Result<u64, AgentError> {
    field
        .and_then(|f| f.trim().parse().ok())
        .ok_or_else(|| AgentError::Corrupt {
            path: path.to_path_buf(),
            message: format!("a record without a valid step: {field:?}"),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eval_curve_reads_back_what_the_writer_wrote() {
        let dir = std::env::temp_dir().join(format!("equirl-curve-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(read_eval_curve(&dir).unwrap(), [], "no metrics.csv yet");
        let mut w = MetricsWriter::create(&dir, &["losses/actor", EVAL_RETURN]).unwrap();
        w.record(100, &[("losses/actor", 1.5)]).unwrap();
        w.record(200, &[("losses/actor", 1.0), (EVAL_RETURN, 0.25)])
            .unwrap();
        w.record(200, &[(EVAL_RETURN, 0.5)]).unwrap();
        drop(w);
        assert_eq!(
            read_eval_curve(&dir).unwrap(),
            [(200, 0.5)],
            "last value per step"
        );
        std::fs::write(dir.join(CSV_FILE), "step,eval/return\n1000,0.5\nabc,0.1\n").unwrap();
        let e = read_eval_curve(&dir).unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("abc"), "{e}");
        std::fs::write(dir.join(CSV_FILE), "step,losses/actor\n").unwrap();
        let e = read_eval_curve(&dir).unwrap_err().to_string();
        assert!(e.contains("no `eval/return` column"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn temp_dir(tag: &str) -> PathBuf {
        crate::testutil::empty_temp_dir(&format!("metrics-{tag}"))
    }

    #[test]
    fn writes_stable_csv_and_jsonl_and_resumes() {
        let dir = temp_dir("rw");
        let cols = ["losses/critic", EVAL_RETURN, TIME_WALL];
        let mut w = MetricsWriter::create(&dir, &cols).unwrap();
        w.record(100, &[("losses/critic", 0.5), (TIME_WALL, 1.25)])
            .unwrap();
        w.record(200, &[(EVAL_RETURN, 0.75), ("losses/critic", f64::NAN)])
            .unwrap();
        w.record(300, &[("losses/critic", 0.25)]).unwrap();
        let csv = std::fs::read_to_string(dir.join(CSV_FILE)).unwrap();
        assert_eq!(
            csv,
            "step,losses/critic,eval/return,time/wall\n100,0.5,,1.25\n200,NaN,0.75,\n300,0.25,,\n"
        );
        let jsonl = std::fs::read_to_string(dir.join(JSONL_FILE)).unwrap();
        let lines: Vec<serde_json::Value> = jsonl
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[1]["eval/return"], 0.75);
        assert!(lines[1]["losses/critic"].is_null());
        let e = w
            .record(400, &[("losses/actor", 1.0)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("losses/actor") && e.contains("losses/critic"),
            "{e}"
        );
        drop(w);

        let mut w = MetricsWriter::resume(&dir, &cols, 200).unwrap();
        w.record(300, &[("losses/critic", 0.125)]).unwrap();
        let csv = std::fs::read_to_string(dir.join(CSV_FILE)).unwrap();
        assert_eq!(
            csv,
            "step,losses/critic,eval/return,time/wall\n100,0.5,,1.25\n200,NaN,0.75,\n300,0.125,,\n"
        );
        let jsonl = std::fs::read_to_string(dir.join(JSONL_FILE)).unwrap();
        assert_eq!(jsonl.lines().count(), 3);
        assert!(MetricsWriter::resume(&dir, &["other"], 200).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
