//! CARMEN laser logs (Radish): the `FLASER` lines.
//!
//! `FLASER n r1 … rn x y θ odom_x odom_y odom_θ ipc_timestamp host logger_timestamp`. Ranges are
//! metres; in the "corrected" logs the pose is the SLAM-corrected one. Other message types
//! (`ODOM`, `PARAM`, `NEFF`, `#` comments) are skipped. The beams span −90° … +90° about the
//! heading: an odd count `n` is spread with both ends included (361 → 0.5°), an even count at
//! `π / n` from −90° (180 → 1°, the last beam at +89°). See [`flaser_beam_angles`].
//!
//! Readings above `clip_range_m` (the no-return value is ≈ 81.9 m) are clipped to it, to emulate
//! the FCE paper's 5 m laser.

use std::io::BufRead;
use std::path::Path;

/// Parser parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarmenParams {
    /// Ranges above this are set to it, m. Default 5.0 (the paper's SICK LMS range).
    pub clip_range_m: f64,
}

impl Default for CarmenParams {
    fn default() -> Self {
        Self { clip_range_m: 5.0 }
    }
}

/// One laser scan with its recorded pose.
#[derive(Debug, Clone, PartialEq)]
pub struct LaserFrame {
    /// 1-based line number in the log.
    pub line: usize,
    /// Ranges, m, clipped.
    pub ranges_m: Vec<f32>,
    /// Recorded x, m.
    pub x_m: f64,
    /// Recorded y, m.
    pub y_m: f64,
    /// Recorded heading, rad.
    pub heading_rad: f64,
    /// IPC timestamp, s.
    pub timestamp_s: f64,
}

/// Why a CARMEN log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CarmenError {
    /// The file could not be opened.
    #[error("{file}: cannot open")]
    Open {
        /// Path.
        file: String,
        /// I/O error.
        source: std::io::Error,
    },
    /// A line could not be read (I/O, gzip or UTF-8 error).
    #[error("{file}:{line}: unreadable line")]
    Read {
        /// Path.
        file: String,
        /// 1-based line number.
        line: usize,
        /// I/O error.
        source: std::io::Error,
    },
    /// A `FLASER` line has too few fields for its beam count.
    #[error("{file}:{line}: FLASER with {beams} beams needs {expected} fields, got {found}")]
    FieldCount {
        /// Path.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Beam count read.
        beams: usize,
        /// Fields needed.
        expected: usize,
        /// Fields found.
        found: usize,
    },
    /// A field does not parse or is not finite.
    #[error("{file}:{line}: field `{field}`: bad value `{value}`")]
    BadField {
        /// Path.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Field name (e.g. `range[17]`, `x`).
        field: String,
        /// The value as written.
        value: String,
    },
    /// The beam count changes within the log.
    #[error("{file}:{line}: {found} beams, earlier scans had {expected}")]
    BeamCountChanged {
        /// Path.
        file: String,
        /// 1-based line number.
        line: usize,
        /// Count of the first scan.
        expected: usize,
        /// Count on this line.
        found: usize,
    },
    /// The log has no `FLASER` line.
    #[error("{file}: no FLASER scans")]
    NoScans {
        /// Path.
        file: String,
    },
}

/// Reads a log; `.gz` files are decompressed.
///
/// # Errors
/// [`CarmenError`], naming the file and line.
pub fn load_log(path: &Path, params: &CarmenParams) -> Result<Vec<LaserFrame>, CarmenError> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| CarmenError::Open {
        file: file.clone(),
        source,
    })?;
    if path.extension().is_some_and(|e| e == "gz") {
        let r = std::io::BufReader::new(flate2::read::MultiGzDecoder::new(f));
        parse_log(r, &file, params)
    } else {
        parse_log(std::io::BufReader::new(f), &file, params)
    }
}

/// Parses `FLASER` lines from a reader; `file` names the source in errors.
///
/// # Errors
/// [`CarmenError`], naming the file and line.
pub fn parse_log(
    mut reader: impl BufRead,
    file: &str,
    params: &CarmenParams,
) -> Result<Vec<LaserFrame>, CarmenError> {
    let mut frames = Vec::new();
    let mut buf = String::new();
    let mut line = 0usize;
    let clip = params.clip_range_m;
    loop {
        buf.clear();
        line += 1;
        let read = reader
            .read_line(&mut buf)
            .map_err(|source| CarmenError::Read {
                file: file.to_owned(),
                line,
                source,
            })?;
        if read == 0 {
            break;
        }
        let mut it = buf.split_whitespace();
        if it.next() != Some("FLASER") {
            continue;
        }
        let fields: Vec<&str> = it.collect();
        let bad = |field: String, value: &str| CarmenError::BadField {
            file: file.to_owned(),
            line,
            field,
            value: value.to_owned(),
        };
        let beams_s = fields.first().copied().unwrap_or("");
        let beams: usize = beams_s
            .parse()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| bad("num_readings".into(), beams_s))?;
        // n, the ranges, x y θ, odom x y θ, ipc_timestamp (host and logger_timestamp optional).
        let expected = 1 + beams + 7;
        if fields.len() < expected {
            return Err(CarmenError::FieldCount {
                file: file.to_owned(),
                line,
                beams,
                expected: expected + 1,
                found: fields.len() + 1,
            });
        }
        let num = |i: usize, name: &dyn Fn() -> String| -> Result<f64, CarmenError> {
            fields[i]
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(name(), fields[i]))
        };
        let mut ranges_m = Vec::with_capacity(beams);
        for k in 0..beams {
            let r = num(1 + k, &|| format!("range[{k}]"))?;
            if r < 0.0 {
                return Err(bad(format!("range[{k}]"), fields[1 + k]));
            }
            ranges_m.push(r.min(clip) as f32);
        }
        let base = 1 + beams;
        let frame = LaserFrame {
            line,
            ranges_m,
            x_m: num(base, &|| "x".into())?,
            y_m: num(base + 1, &|| "y".into())?,
            heading_rad: num(base + 2, &|| "theta".into())?,
            timestamp_s: num(base + 6, &|| "ipc_timestamp".into())?,
        };
        if let Some(first) = frames.first().map(|f: &LaserFrame| f.ranges_m.len())
            && first != beams
        {
            return Err(CarmenError::BeamCountChanged {
                file: file.to_owned(),
                line,
                expected: first,
                found: beams,
            });
        }
        frames.push(frame);
    }
    if frames.is_empty() {
        return Err(CarmenError::NoScans {
            file: file.to_owned(),
        });
    }
    Ok(frames)
}

/// Beam angles relative to the heading, rad, for an `FLASER` scan of `count` beams over
/// −90° … +90° (see the module docs).
#[must_use]
pub fn flaser_beam_angles(count: usize) -> Vec<f64> {
    let pi = std::f64::consts::PI;
    let inc = if count <= 1 {
        0.0
    } else if count % 2 == 1 {
        pi / (count - 1) as f64
    } else {
        pi / count as f64
    };
    crate::fce::beam_angles(-0.5 * pi, inc, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<LaserFrame>, CarmenError> {
        parse_log(text.as_bytes(), "t.log", &CarmenParams::default())
    }

    #[test]
    fn parses_and_clips() {
        let f = parse("# c\nODOM 1 2 3\nFLASER 3 1.5 81.91 4.9 1 2 0.5 1 2 0.5 7.25 host 7.3\n")
            .unwrap();
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].line, 3);
        assert_eq!(f[0].ranges_m, vec![1.5, 5.0, 4.9]);
        assert_eq!((f[0].x_m, f[0].y_m, f[0].heading_rad), (1.0, 2.0, 0.5));
        assert_eq!(f[0].timestamp_s, 7.25);
    }

    #[test]
    fn errors_name_the_line() {
        let e =
            parse("FLASER 2 1 1 0 0 0 0 0 0 1 h 1\nFLASER 2 1 x 0 0 0 0 0 0 1 h 1\n").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("t.log:2: field `range[1]`: bad value `x`"),
            "{e}"
        );
        let e = parse("\n\nFLASER 3 1 1 0 0\n").unwrap_err();
        assert!(
            matches!(
                e,
                CarmenError::FieldCount {
                    line: 3,
                    beams: 3,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse("FLASER 1 1 0 0 0 0 0 0 1\nFLASER 2 1 1 0 0 0 0 0 0 1\n").unwrap_err();
        assert!(
            matches!(e, CarmenError::BeamCountChanged { line: 2, .. }),
            "{e}"
        );
        let e = parse("ODOM 1\n").unwrap_err();
        assert!(matches!(e, CarmenError::NoScans { .. }), "{e}");
        let e = parse_log(
            &b"FLASER 1 1 0 0 0 0 0 0 1\n\xff\xfe\n"[..],
            "b",
            &CarmenParams::default(),
        )
        .unwrap_err();
        assert!(matches!(e, CarmenError::Read { line: 2, .. }), "{e}");
    }

    #[test]
    fn beam_angles_for_both_logs() {
        let a = flaser_beam_angles(361);
        assert!((a[0] + std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((a[360] - std::f64::consts::FRAC_PI_2).abs() < 1e-14);
        let b = flaser_beam_angles(180);
        assert!((b[1] - b[0] - 1f64.to_radians()).abs() < 1e-15);
        assert!((b[179] - 89f64.to_radians()).abs() < 1e-14);
    }
}
