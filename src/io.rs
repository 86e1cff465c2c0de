//! Column tables and files: CSV with named columns, atomic writes, JSON reading.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A table of named f64 columns of equal length, the in-memory form of a run or road CSV.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    names: Vec<String>,
    columns: Vec<Vec<f64>>,
}

impl Table {
    /// An empty table.
    pub fn new() -> Self {
        Self::default()
    }

    /// Append a column. Panics only on a programming error (duplicate name or wrong length).
    pub fn push(&mut self, name: impl Into<String>, values: Vec<f64>) {
        let name = name.into();
        assert!(self.index_of(&name).is_none(), "duplicate column {name}");
        if let Some(first) = self.columns.first() {
            assert_eq!(
                first.len(),
                values.len(),
                "column {name} has the wrong length"
            );
        }
        self.names.push(name);
        self.columns.push(values);
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Column names in order.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// The column called `name`, if present.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        self.index_of(name).map(|i| self.columns[i].as_slice())
    }

    /// The column called `name`, or an error naming `source` (usually the file).
    pub fn column(&self, name: &str, source: &str) -> Result<&[f64]> {
        self.get(name).ok_or_else(|| {
            Error::Invalid(format!(
                "{source}: missing column `{name}` (has: {})",
                self.names.join(", ")
            ))
        })
    }

    /// Write as CSV (header, then rows; numbers in Rust's shortest round-trip form).
    pub fn to_csv_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.rows() * self.names.len() * 20 + 64);
        // The header through the csv crate: a name with a comma or a quote (an imported
        // log's) is quoted as RFC 4180 says; plain names come out as they are.
        let mut header = csv::Writer::from_writer(Vec::new());
        header.write_record(&self.names).expect("csv into memory");
        out.extend_from_slice(&header.into_inner().expect("csv into memory"));
        let mut buffer = ryu_like::Buffer::default();
        for row in 0..self.rows() {
            for (j, col) in self.columns.iter().enumerate() {
                if j > 0 {
                    out.push(b',');
                }
                out.extend_from_slice(buffer.format(col[row]).as_bytes());
            }
            out.push(b'\n');
        }
        out
    }

    /// Read a CSV with a header row; every cell must be a finite number.
    pub fn read_csv(path: &Path) -> Result<Table> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .from_reader(file);
        let headers = reader
            .headers()
            .map_err(|e| Error::line(path, 1, format!("cannot read the header: {e}")))?
            .clone();
        let names: Vec<String> = headers.iter().map(|h| h.trim().to_string()).collect();
        if names.is_empty() || names.iter().any(String::is_empty) {
            return Err(Error::line(path, 1, "the header has an empty column name"));
        }
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(Error::line(
                    path,
                    1,
                    format!("column `{name}` appears twice"),
                ));
            }
        }
        let mut columns = vec![Vec::new(); names.len()];
        for (row, record) in reader.records().enumerate() {
            let line = row + 2;
            let record = record.map_err(|e| Error::line(path, line, e.to_string()))?;
            if record.len() != names.len() {
                return Err(Error::line(
                    path,
                    line,
                    format!("{} fields, the header has {}", record.len(), names.len()),
                ));
            }
            for (j, cell) in record.iter().enumerate() {
                let value: f64 = cell.trim().parse().map_err(|_| {
                    Error::line(
                        path,
                        line,
                        format!("column `{}`: `{cell}` is not a number", names[j]),
                    )
                })?;
                if !value.is_finite() {
                    return Err(Error::line(
                        path,
                        line,
                        format!("column `{}`: value {cell} is not finite", names[j]),
                    ));
                }
                columns[j].push(value);
            }
        }
        Ok(Table { names, columns })
    }
}

/// Shortest round-trip formatting of f64 without extra dependencies.
mod ryu_like {
    use std::fmt::Write;

    #[derive(Default)]
    pub struct Buffer(String);

    impl Buffer {
        pub fn format(&mut self, value: f64) -> &str {
            self.0.clear();
            // `{}` on f64 prints the shortest string that parses back to the same value.
            let _ = write!(self.0, "{value}");
            &self.0
        }
    }
}

/// Write `bytes` to `path` atomically: a temporary file in the same folder, then rename.
/// A killed job leaves either the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| {
        let mut file = std::fs::File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        file.write_all(bytes).map_err(|e| Error::io(tmp, e))?;
        file.sync_all().map_err(|e| Error::io(tmp, e))
    })
}

/// The one atomic writer: `write` fills a temporary file in `path`'s folder
/// (`.NAME.tmp-PID.EXT`: the process id for [`remove_stale_temporaries`], the extension kept
/// for writers that choose a format by it), which is then renamed to `path`; on an error
/// the temporary file is removed and `path` is left as it was.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let file_name = path
        .file_name()
        .ok_or_else(|| Error::Invalid(format!("{}: not a file path", path.display())))?
        .to_string_lossy();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    let tmp = dir.join(format!(".{file_name}.tmp-{}{ext}", std::process::id()));
    let result =
        write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    hex::encode(Sha256::digest(bytes))
}

/// Check that `bytes` (the contents of `path`) have the SHA-256 `want`; the error names the file.
pub fn check_sha256(path: &Path, bytes: &[u8], want: &str) -> Result<()> {
    let sum = sha256_hex(bytes);
    if sum == want {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "{}: checksum mismatch (recorded {want}, file {sum}): the file is corrupted or was changed",
            path.display()
        )))
    }
}

/// Remove the temporary files that writers killed mid-write (kill -9, a power cut) left in
/// `dir`: names holding `.tmp-PID` (the atomic writers' pattern) whose process is gone.
/// Files of a live process (another job writing there) are kept. Returns how many went.
pub fn remove_stale_temporaries(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(at) = name.find(".tmp-") else {
            continue;
        };
        let digits: String = name[at + 5..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        let Ok(pid) = digits.parse::<i32>() else {
            continue;
        };
        if pid as u32 != std::process::id() && !process_alive(pid) && e.path().is_file() {
            removed += usize::from(std::fs::remove_file(e.path()).is_ok());
        }
    }
    removed
}

/// Whether a process with this id exists (signal 0 probes without sending anything).
pub fn process_alive(pid: i32) -> bool {
    if pid <= 0 {
        return false;
    }
    // SAFETY: kill(2) with signal 0 only checks for the process; no memory is involved.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Lexically normalise a path: drop `.` and fold `dir/..` (no file-system access).
pub fn normalize(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out: Vec<Component> = Vec::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => match out.last() {
                Some(Component::Normal(_)) => {
                    out.pop();
                }
                Some(Component::RootDir) => {}
                _ => out.push(c),
            },
            other => out.push(other),
        }
    }
    if out.is_empty() {
        PathBuf::from(".")
    } else {
        out.iter().collect()
    }
}

/// `path` made absolute against the current folder and normalised (no file-system access
/// beyond the current folder: the path need not exist).
pub fn absolute(path: &Path) -> Result<PathBuf> {
    if path.is_absolute() {
        return Ok(normalize(path));
    }
    let here = std::env::current_dir().map_err(|e| Error::io(Path::new("."), e))?;
    Ok(normalize(&here.join(path)))
}

/// The path that leads from folder `base` to `path`, both absolute and normalised
/// (`../` where they part), as a config beside `base` would name it.
pub fn relative_to(path: &Path, base: &Path) -> PathBuf {
    let (p, b): (Vec<_>, Vec<_>) = (path.components().collect(), base.components().collect());
    let common = p.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut out = PathBuf::new();
    for _ in common..b.len() {
        out.push("..");
    }
    for c in &p[common..] {
        out.push(c);
    }
    if out.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        out
    }
}

/// Refuse an output path that is an input (the same file, however it is spelled), or the
/// input's sidecar: writing it would destroy the data being read.
pub fn refuse_overwriting_input(out: &Path, input: &Path, flag: &str) -> Result<()> {
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    };
    let sidecar = input.with_extension("json");
    if same(out, input) || same(out, &sidecar) {
        return Err(Error::Invalid(format!(
            "{flag} {}: that is the input {} (or its sidecar); write the estimates elsewhere (nothing was written)",
            out.display(),
            input.display()
        )));
    }
    Ok(())
}

/// Read a JSON file into `T`; serde's message (with line and column) names the file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_json(&text, path)
}

/// Parse JSON text that came from `path` (used in messages).
pub fn parse_json<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T> {
    // A UTF-8 byte-order mark (some Windows editors write one) is not part of the JSON.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    serde_json::from_str(text)
        .map_err(|e| Error::line(path, e.line(), format!("column {}: {}", e.column(), e)))
}

/// Serialise `value` as pretty JSON with a trailing newline.
pub fn to_json_bytes<T: serde::Serialize>(value: &T) -> Vec<u8> {
    let mut bytes = serde_json::to_vec_pretty(value).expect("serialising plain data cannot fail");
    bytes.push(b'\n');
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip_is_exact() {
        let mut t = Table::new();
        t.push("t_s", vec![0.0, 0.001, 1.0 / 3.0]);
        t.push("z_m", vec![-1e-300, 12345.678, f64::MIN_POSITIVE]);
        let dir = std::env::temp_dir().join(format!("rs-io-{}", std::process::id()));
        let path = dir.join("t.csv");
        write_atomic(&path, &t.to_csv_bytes()).unwrap();
        let back = Table::read_csv(&path).unwrap();
        assert_eq!(back, t);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A temporary file of a dead process goes; one of this (live) process and other files stay.
    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        let dir = std::env::temp_dir().join(format!("rs-io-stale-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // PIDs above the kernel's pid_max (at most 2^22) cannot be alive.
        let dead = dir.join(".best.bpk.tmp-99999999");
        let mine = dir.join(format!(".x.csv.tmp-{}", std::process::id()));
        let plot = dir.join("rmse_k.tmp-99999998.png");
        let kept = dir.join("state.json");
        for f in [&dead, &mine, &plot, &kept] {
            std::fs::write(f, b"x").unwrap();
        }
        assert_eq!(remove_stale_temporaries(&dir), 2);
        assert!(!dead.exists() && !plot.exists() && mine.exists() && kept.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Joining the relative path to its base and normalising gives the path back.
    #[test]
    fn relative_to_leads_from_the_base_to_the_path() {
        for (path, base, want) in [
            ("/r/datasets/tiny", "/r/search/x", "../../datasets/tiny"),
            ("/r/search/x/ck", "/r/search/x", "ck"),
            ("/r", "/r", "."),
            ("/a/b", "/c", "../a/b"),
        ] {
            let got = relative_to(Path::new(path), Path::new(base));
            assert_eq!(got, PathBuf::from(want), "{path} from {base}");
            assert_eq!(normalize(&Path::new(base).join(&got)), PathBuf::from(path));
        }
    }

    /// A float that serde_json's default parser reads one bit off (issue 18) round-trips.
    #[test]
    fn json_floats_round_trip_bit_for_bit() {
        for v in [
            0.10708883023199041f64,
            1.0 / 3.0,
            2.2250738585072014e-308,
            0.1,
        ] {
            let back: f64 = serde_json::from_str(&serde_json::to_string(&v).unwrap()).unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{v}");
        }
    }

    #[test]
    fn bad_cells_name_the_line_and_column() {
        let dir = std::env::temp_dir().join(format!("rs-io-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.csv");
        std::fs::write(&path, "a,b\n1,2\n3,NaN\n").unwrap();
        let err = Table::read_csv(&path).unwrap_err().to_string();
        assert!(err.contains("line 3") && err.contains("`b`"), "{err}");
        std::fs::write(&path, "a,b\n1,2\n3,x\n").unwrap();
        let err = Table::read_csv(&path).unwrap_err().to_string();
        assert!(
            err.contains("line 3") && err.contains("not a number"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
