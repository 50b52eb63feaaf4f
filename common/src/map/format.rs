//! Map files: Moving AI `.map` and our own text format.
//!
//! Both share one layout: header lines `key value`, a line `map`, then `height` rows of `width`
//! characters, row 0 at the top. `.` and `G` are free; `@`, `O`, `T` and `W` (water, not
//! passable from land) are blocked; `S` (swamp) is free.
//!
//! - **Moving AI** (`type octile`; Sturtevant 2012): the header is `type`, `height`, `width`. The
//!   file has no scale, so the caller gives `resolution_m`.
//! - **vtolflock** (`type vtolflock`): as Moving AI plus a `resolution_m R` line (metres per
//!   cell) and an optional `origin_m X Y` line (world position of the bottom-left corner).
//!
//! ```text
//! type vtolflock
//! height 3
//! width 4
//! resolution_m 0.05
//! map
//! @@@@
//! @..@
//! @@@@
//! ```

use std::path::Path;

use nalgebra::Point2;

use super::grid::{GridError, OccupancyGrid};

/// Which header dialect a map file uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapKind {
    /// Moving AI `type octile`: no scale in the file.
    MovingAi,
    /// Our `type vtolflock`: carries `resolution_m` (and optionally `origin_m`).
    Vtolflock,
}

/// Why a map file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MapFileError {
    /// The file could not be read.
    #[error("{file}: cannot read")]
    Io {
        /// Path of the file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A required header field is missing before `map`.
    #[error("{file}: header field `{field}` is missing")]
    MissingField {
        /// Path of the file.
        file: String,
        /// The missing field.
        field: &'static str,
    },
    /// A header line has a bad or unknown value.
    #[error("{file}:{line}: header field `{field}`: bad value `{value}`")]
    BadField {
        /// Path of the file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The field name as written.
        field: String,
        /// The value as written.
        value: String,
    },
    /// A map row has the wrong length.
    #[error("{file}:{line}: row has {found} cells, the header says width {expected}")]
    RowLength {
        /// Path of the file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// `width` from the header.
        expected: usize,
        /// Characters found.
        found: usize,
    },
    /// The file ends before `height` rows.
    #[error("{file}: {found} map rows, the header says height {expected}")]
    RowCount {
        /// Path of the file.
        file: String,
        /// `height` from the header.
        expected: usize,
        /// Rows found.
        found: usize,
    },
    /// A map character is not one of `. G S @ O T W`.
    #[error("{file}:{line}:{column}: unknown terrain character {ch:?}")]
    BadTerrain {
        /// Path of the file.
        file: String,
        /// 1-based line number.
        line: usize,
        /// 1-based column.
        column: usize,
        /// The character.
        ch: char,
    },
    /// The header values do not make a valid grid (e.g. zero size, resolution ≤ 0).
    #[error("{file}: not a valid grid")]
    Grid {
        /// Path of the file.
        file: String,
        /// The grid error.
        source: GridError,
    },
}

/// Reads a map file (either dialect). `default_resolution_m` scales a Moving AI map; a vtolflock
/// map's own `resolution_m` wins.
///
/// # Errors
/// [`MapFileError`], naming the file, line and offending value.
pub fn load_map(
    path: &Path,
    default_resolution_m: f64,
) -> Result<(OccupancyGrid, MapKind), MapFileError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| MapFileError::Io {
        file: file.clone(),
        source,
    })?;
    parse_map(&text, &file, default_resolution_m)
}

/// Parses map text; `file` names the source in errors. See [`load_map`].
///
/// # Errors
/// [`MapFileError`], naming the file, line and offending value.
pub fn parse_map(
    text: &str,
    file: &str,
    default_resolution_m: f64,
) -> Result<(OccupancyGrid, MapKind), MapFileError> {
    let mut kind = None;
    let mut width = None;
    let mut height = None;
    let mut resolution_m = None;
    let mut origin_m = None;
    let mut lines = text.lines().enumerate();
    let bad = |line: usize, field: &str, value: &str| MapFileError::BadField {
        file: file.to_owned(),
        line: line + 1,
        field: field.to_owned(),
        value: value.to_owned(),
    };
    let mut saw_map = false;
    for (n, raw) in lines.by_ref() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if line == "map" {
            saw_map = true;
            break;
        }
        let (key, value) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
        let value = value.trim();
        match key {
            "type" => {
                kind = Some(match value {
                    "octile" => MapKind::MovingAi,
                    "vtolflock" => MapKind::Vtolflock,
                    _ => return Err(bad(n, key, value)),
                });
            }
            "width" => width = Some(value.parse::<usize>().map_err(|_| bad(n, key, value))?),
            "height" => height = Some(value.parse::<usize>().map_err(|_| bad(n, key, value))?),
            "resolution_m" => {
                resolution_m = Some(value.parse::<f64>().map_err(|_| bad(n, key, value))?);
            }
            "origin_m" => {
                let mut it = value.split_whitespace().map(str::parse::<f64>);
                match (it.next(), it.next(), it.next()) {
                    (Some(Ok(x)), Some(Ok(y)), None) if x.is_finite() && y.is_finite() => {
                        origin_m = Some(Point2::new(x, y));
                    }
                    _ => return Err(bad(n, key, value)),
                }
            }
            _ => return Err(bad(n, key, value)),
        }
    }
    let missing = |field: &'static str| MapFileError::MissingField {
        file: file.to_owned(),
        field,
    };
    let kind = kind.ok_or_else(|| missing("type"))?;
    let width = width.ok_or_else(|| missing("width"))?;
    let height = height.ok_or_else(|| missing("height"))?;
    if !saw_map {
        return Err(missing("map"));
    }
    let resolution_m = match kind {
        MapKind::MovingAi => resolution_m.unwrap_or(default_resolution_m),
        MapKind::Vtolflock => resolution_m.ok_or_else(|| missing("resolution_m"))?,
    };
    let mut blocked = Vec::with_capacity(width.saturating_mul(height).min(1 << 26));
    let mut rows = 0;
    for (n, raw) in lines {
        let row = raw.trim_end_matches(['\r', '\n']);
        if rows == height {
            if row.trim().is_empty() {
                continue;
            }
            return Err(MapFileError::RowCount {
                file: file.to_owned(),
                expected: height,
                found: rows + 1,
            });
        }
        let found = row.chars().count();
        if found != width {
            return Err(MapFileError::RowLength {
                file: file.to_owned(),
                line: n + 1,
                expected: width,
                found,
            });
        }
        for (col, ch) in row.chars().enumerate() {
            blocked.push(match ch {
                '.' | 'G' | 'S' => false,
                '@' | 'O' | 'T' | 'W' => true,
                _ => {
                    return Err(MapFileError::BadTerrain {
                        file: file.to_owned(),
                        line: n + 1,
                        column: col + 1,
                        ch,
                    });
                }
            });
        }
        rows += 1;
    }
    if rows != height {
        return Err(MapFileError::RowCount {
            file: file.to_owned(),
            expected: height,
            found: rows,
        });
    }
    let grid = OccupancyGrid::new(width, height, resolution_m, blocked).map_err(|source| {
        MapFileError::Grid {
            file: file.to_owned(),
            source,
        }
    })?;
    Ok((
        grid.with_origin(origin_m.unwrap_or_else(Point2::origin)),
        kind,
    ))
}

impl OccupancyGrid {
    /// The grid in our own `type vtolflock` text format (round-trips through [`parse_map`]).
    #[must_use]
    pub fn to_vtolflock_text(&self) -> String {
        let mut s = format!(
            "type vtolflock\nheight {}\nwidth {}\nresolution_m {}\n",
            self.height(),
            self.width(),
            self.resolution_m()
        );
        let o = self.origin_m();
        if o != Point2::origin() {
            s.push_str(&format!("origin_m {} {}\n", o.x, o.y));
        }
        s.push_str("map\n");
        for row in self.blocked_flags().chunks(self.width()) {
            s.extend(row.iter().map(|&b| if b { '@' } else { '.' }));
            s.push('\n');
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Cell;

    #[test]
    fn parses_moving_ai_with_given_resolution() {
        let text = "type octile\nheight 2\nwidth 3\nmap\n@.T\n.G.\n";
        let (g, kind) = parse_map(text, "t.map", 0.5).unwrap();
        assert_eq!(kind, MapKind::MovingAi);
        assert_eq!((g.width(), g.height(), g.resolution_m()), (3, 2, 0.5));
        assert!(g.is_blocked(Cell::new(0, 0)));
        assert!(g.is_free(Cell::new(1, 0)));
        assert!(g.is_blocked(Cell::new(2, 0)));
        assert!(g.is_free(Cell::new(1, 1)));
    }

    #[test]
    fn vtolflock_round_trips() {
        let text = "type vtolflock\nheight 3\nwidth 4\nresolution_m 0.05\norigin_m 1 -2\nmap\n@@@@\n@..@\n@@@@\n";
        let (g, kind) = parse_map(text, "t.map", 1.0).unwrap();
        assert_eq!(kind, MapKind::Vtolflock);
        assert_eq!(g.resolution_m(), 0.05);
        assert_eq!(g.origin_m(), Point2::new(1.0, -2.0));
        assert_eq!(g.to_vtolflock_text(), text);
    }

    #[test]
    fn errors_name_line_and_value() {
        let e = parse_map("type octile\nheight 2\nwidth 3\nmap\n@.\n...\n", "f", 1.0).unwrap_err();
        assert!(
            matches!(
                e,
                MapFileError::RowLength {
                    line: 5,
                    expected: 3,
                    found: 2,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_map("type octile\nheight 1\nwidth 3\nmap\n@x.\n", "f", 1.0).unwrap_err();
        assert!(
            matches!(
                e,
                MapFileError::BadTerrain {
                    line: 5,
                    column: 2,
                    ch: 'x',
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_map("type hex\nheight 1\nwidth 3\nmap\n...\n", "f", 1.0).unwrap_err();
        assert!(
            e.to_string()
                .contains("f:1: header field `type`: bad value `hex`"),
            "{e}"
        );
        let e = parse_map("type vtolflock\nheight 1\nwidth 3\nmap\n...\n", "f", 1.0).unwrap_err();
        assert!(
            matches!(
                e,
                MapFileError::MissingField {
                    field: "resolution_m",
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_map("type octile\nheight 2\nwidth 3\nmap\n...\n", "f", 1.0).unwrap_err();
        assert!(
            matches!(
                e,
                MapFileError::RowCount {
                    expected: 2,
                    found: 1,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse_map("type octile\nheight 1\nwidth 3\nmap\n...\n", "f", -1.0).unwrap_err();
        assert!(matches!(e, MapFileError::Grid { .. }), "{e}");
    }
}
