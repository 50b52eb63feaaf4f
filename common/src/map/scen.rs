//! Moving AI `.scen` scenario files (Sturtevant 2012).
//!
//! The first line is `version 1`; each further line is one problem with 9 tab-separated fields:
//! bucket, map, width, height, start x, start y, goal x, goal y, optimal length. Coordinates are
//! cells (x column, y row from the top). The optimal length is for 8-connected moves, diagonal
//! cost √2, no corner cutting.

use std::path::Path;

use serde::Serialize;

use super::grid::Cell;

/// One problem of a `.scen` file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// Difficulty bucket.
    pub bucket: u32,
    /// Map file name as written.
    pub map: String,
    /// Map width in cells, as written.
    pub width: usize,
    /// Map height in cells, as written.
    pub height: usize,
    /// Start cell.
    pub start: Cell,
    /// Goal cell.
    pub goal: Cell,
    /// Optimal path length in cells (diagonal √2, no corner cutting).
    pub optimal_length: f64,
}

/// Why a `.scen` file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScenFileError {
    /// The file could not be read.
    #[error("{file}: cannot read")]
    Io {
        /// Path of the file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The first line is not `version 1`.
    #[error("{file}:1: expected `version 1`, got `{value}`")]
    Version {
        /// Path of the file.
        file: String,
        /// The first line.
        value: String,
    },
    /// A line does not have 9 tab-separated fields.
    #[error("{file}:{line}: expected 9 tab-separated fields, got {found}")]
    FieldCount {
        /// Path of the file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Fields found.
        found: usize,
    },
    /// A field does not parse.
    #[error("{file}:{line}: field `{field}`: bad value `{value}`")]
    BadField {
        /// Path of the file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Field name.
        field: &'static str,
        /// The value as written.
        value: String,
    },
}

/// Reads a `.scen` file.
///
/// # Errors
/// [`ScenFileError`], naming the file, line, field and value.
pub fn load_scen(path: &Path) -> Result<Vec<Scenario>, ScenFileError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ScenFileError::Io {
        file: file.clone(),
        source,
    })?;
    parse_scen(&text, &file)
}

/// Parses `.scen` text; `file` names the source in errors.
///
/// # Errors
/// [`ScenFileError`], naming the file, line, field and value.
pub fn parse_scen(text: &str, file: &str) -> Result<Vec<Scenario>, ScenFileError> {
    let mut lines = text.lines().enumerate();
    let first = lines.next().map_or("", |(_, l)| l.trim());
    let version_ok = first
        .strip_prefix("version")
        .is_some_and(|v| matches!(v.trim(), "1" | "1.0"));
    if !version_ok {
        return Err(ScenFileError::Version {
            file: file.to_owned(),
            value: first.to_owned(),
        });
    }
    let mut out = Vec::new();
    for (n, raw) in lines {
        let line = raw.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split('\t').collect();
        if f.len() != 9 {
            return Err(ScenFileError::FieldCount {
                file: file.to_owned(),
                line: n + 1,
                found: f.len(),
            });
        }
        let bad = |field: &'static str, value: &str| ScenFileError::BadField {
            file: file.to_owned(),
            line: n + 1,
            field,
            value: value.to_owned(),
        };
        let int = |i: usize, field: &'static str| {
            f[i].trim().parse::<usize>().map_err(|_| bad(field, f[i]))
        };
        let optimal_length = f[8]
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| bad("optimal_length", f[8]))?;
        out.push(Scenario {
            bucket: f[0].trim().parse().map_err(|_| bad("bucket", f[0]))?,
            map: f[1].to_owned(),
            width: int(2, "width")?,
            height: int(3, "height")?,
            start: Cell::new(int(4, "start_x")?, int(5, "start_y")?),
            goal: Cell::new(int(6, "goal_x")?, int(7, "goal_y")?),
            optimal_length,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines() {
        let s = parse_scen(
            "version 1\n0\tm.map\t512\t512\t105\t484\t105\t485\t1.00000000\n",
            "s",
        )
        .unwrap();
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].start, Cell::new(105, 484));
        assert_eq!(s[0].goal, Cell::new(105, 485));
        assert_eq!(s[0].optimal_length, 1.0);
    }

    #[test]
    fn errors_name_line_and_field() {
        let e = parse_scen("version 2\n", "s").unwrap_err();
        assert!(matches!(e, ScenFileError::Version { .. }), "{e}");
        let e = parse_scen("version 1\n0\tm\t1\t1\t0\t0\t0\n", "s").unwrap_err();
        assert!(
            matches!(
                e,
                ScenFileError::FieldCount {
                    line: 2,
                    found: 7,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_scen("version 1\n\n0\tm\t1\t1\tx\t0\t0\t0\t1\n", "s").unwrap_err();
        assert!(
            e.to_string()
                .contains("s:3: field `start_x`: bad value `x`"),
            "{e}"
        );
    }
}
