//! The library's error type. Messages are lowercase and name the file, line or field.

use std::path::Path;

/// Every error roadsense's library can return.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {cause}")]
    Io { path: String, cause: std::io::Error },
    /// A config or parameter field has a bad value; `place` names the file and field.
    #[error("{place}: {message}")]
    Field { place: String, message: String },
    /// A line of a text file could not be understood.
    #[error("{path}: line {line}: {message}")]
    Line {
        path: String,
        line: usize,
        message: String,
    },
    /// Anything else the caller handed in that cannot be used.
    #[error("{0}")]
    Invalid(String),
}

/// The library's result type.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Error::Io {
            path: path.display().to_string(),
            cause: source,
        }
    }

    /// A bad field value; `place` is e.g. `configs/sim/c60.json: field duration_s`.
    pub fn field(place: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Field {
            place: place.into(),
            message: message.into(),
        }
    }

    /// A bad line of a text file (1-based line number).
    pub fn line(path: &Path, line: usize, message: impl Into<String>) -> Self {
        Error::Line {
            path: path.display().to_string(),
            line,
            message: message.into(),
        }
    }
}

/// Check a real field: finite and within `lo ..= hi` (its documented range). `place` names
/// the file; the error names the field and the range.
pub fn check_real(place: &str, field: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(Error::field(
            format!("{place}: field {field}"),
            format!("must lie in [{lo:e}, {hi:e}], got {value}"),
        ))
    }
}

/// Check a positive real field: finite and within `(0, hi]`.
pub fn check_positive(place: &str, field: &str, value: f64, hi: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 && value <= hi {
        Ok(())
    } else {
        Err(Error::field(
            format!("{place}: field {field}"),
            format!("must lie in (0, {hi:e}], got {value}"),
        ))
    }
}

/// Check a count field: within `lo ..= hi` (bounds that keep allocations sane).
pub fn check_count(place: &str, field: &str, value: usize, lo: usize, hi: usize) -> Result<()> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(Error::field(
            format!("{place}: field {field}"),
            format!("must lie in {lo} ..= {hi}, got {value}"),
        ))
    }
}
