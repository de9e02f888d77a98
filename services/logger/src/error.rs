//! Errors of the record.
use std::path::PathBuf;

/// Why the record could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// `ticks.csv` could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A row could not be written.
    #[error("ticks.csv: {0}")]
    Csv(#[from] csv::Error),
    /// The rows could not be flushed.
    #[error("ticks.csv: {0}")]
    Flush(#[from] std::io::Error),
    /// The MCAP recording could not be written.
    #[error("run.mcap: {0}")]
    Mcap(#[from] mcap::McapError),
}
