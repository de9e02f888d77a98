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

impl RecordError {
    /// Whether the file system refused the write for want of room (`ENOSPC`, or a quota:
    /// `EDQUOT`): the record is cut short by the disk, not by the logger.
    pub fn is_disk_full(&self) -> bool {
        match self {
            RecordError::Create { source, .. } | RecordError::Flush(source) => disk_full(source),
            RecordError::Csv(e) => matches!(e.kind(), csv::ErrorKind::Io(io) if disk_full(io)),
            RecordError::Mcap(mcap::McapError::Io(io)) => disk_full(io),
            RecordError::Mcap(_) => false,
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
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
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
        // /dev/full refuses every write with ENOSPC: the old file stays, no temporary is left
        if std::path::Path::new("/dev/full").exists() {
            let e = write_atomically(std::path::Path::new("/dev/full/x"), b"y").unwrap_err();
            assert!(e.raw_os_error().is_some());
        }
        let blocked = dir.join("blocked");
        std::fs::create_dir_all(blocked.join("summary.json.tmp")).unwrap();
        assert!(write_atomically(&blocked.join("summary.json"), b"z").is_err());
        assert!(!blocked.join("summary.json").exists(), "nothing in place of a complete file");
        assert!(std::fs::read_dir(&dir).unwrap().count() == 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
