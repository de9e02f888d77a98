//! Errors of the record.
use std::path::PathBuf;

/// Why the record could not be written: the file in the message, the cause as the source
/// (print it with its chain: `hil_interfaces::Chain`).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// `ticks.csv` could not be created.
    #[error("cannot create {}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A row could not be written.
    #[error("ticks.csv")]
    Csv(#[from] csv::Error),
    /// The rows could not be flushed.
    #[error("ticks.csv")]
    Flush(#[from] std::io::Error),
    /// The MCAP recording could not be written.
    #[error("run.mcap")]
    Mcap(#[source] std::io::Error),
    /// A parameter change could not be recorded.
    #[error("params.csv")]
    Params(#[source] std::io::Error),
}

impl RecordError {
    /// Whether the file system refused the write for want of room (`ENOSPC`, or a quota:
    /// `EDQUOT`): the record is cut short by the disk, not by the logger.
    pub fn is_disk_full(&self) -> bool {
        match self {
            RecordError::Create { source, .. }
            | RecordError::Flush(source)
            | RecordError::Mcap(source)
            | RecordError::Params(source) => disk_full(source),
            RecordError::Csv(e) => matches!(e.kind(), csv::ErrorKind::Io(io) if disk_full(io)),
        }
    }
}

/// Whether an I/O error says the disk (or the user's quota) is full.
pub fn disk_full(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull
        || e.kind() == std::io::ErrorKind::QuotaExceeded
        || matches!(e.raw_os_error(), Some(libc_enospc::ENOSPC | libc_enospc::EDQUOT))
}

/// The two errno values (Linux), without a dependency for them.
mod libc_enospc {
    pub const ENOSPC: i32 = 28;
    pub const EDQUOT: i32 = 122;
}

/// Writes `bytes` to `path` whole or not at all: into `<path>.tmp` beside it, synced, then
/// renamed over `path`. A write that fails (a full disk) removes the temporary file and
/// leaves what was at `path` before, so no reader ever finds an empty or half-written file.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    // a name of this write alone: two writers of one file never share a temporary copy
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.{}.tmp", std::process::id(), N.fetch_add(1, Ordering::Relaxed)));
    let tmp = path.with_file_name(name);
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    match written.and_then(|()| std::fs::rename(&tmp, path)) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_told_apart_from_other_errors() {
        let full = std::io::Error::from_raw_os_error(28);
        assert!(disk_full(&full) && disk_full(&std::io::Error::from_raw_os_error(122)));
        assert!(!disk_full(&std::io::Error::from_raw_os_error(5)), "EIO is not a full disk");
        assert!(RecordError::Flush(full).is_disk_full());
        assert!(!RecordError::Flush(std::io::Error::other("x")).is_disk_full());
    }

    #[test]
    fn an_atomic_write_replaces_the_file_whole_or_leaves_it() {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
        let dir = std::env::temp_dir().join(format!("hil-atomic-{}-{nanos:x}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("summary.json");
        write_atomically(&path, b"{\"a\": 1}\n").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"{\"a\": 1}\n");
        // a rename that fails (the target is a folder) leaves the folder and no temporary file
        let blocked = dir.join("blocked.json");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        assert!(write_atomically(&blocked, b"z").is_err());
        assert!(blocked.join("inside").is_dir(), "what was there stays");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name()).collect();
        assert_eq!(names.len(), 2, "no temporary file left: {names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[cfg(test)]
mod chain_tests {
    use super::*;

    #[test]
    fn the_file_is_the_message_and_the_cause_its_source() {
        let e = RecordError::Flush(std::io::Error::other("No space left on device"));
        assert_eq!(e.to_string(), "ticks.csv");
        let source = std::error::Error::source(&e).map(|s| s.to_string());
        assert_eq!(source.as_deref(), Some("No space left on device"));
    }
}
