//! The errors and file creation every output of a run shares (the reports, the plots, the QP
//! dumps).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Why the output could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// OS error.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("{path}: plot failed: {message}")]
    Plot {
        /// File.
        path: PathBuf,
        /// What plotters said.
        message: String,
    },
}

/// Creates `path` for writing, with the error naming it.
pub fn create(path: &Path) -> Result<BufWriter<File>, ReportError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|source| ReportError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// Maps an I/O error on `path` to [`ReportError::Io`].
pub fn io(path: &Path) -> impl Fn(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}
