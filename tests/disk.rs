//! A run on a disk without room for its record: refused up front naming both figures; with
//! `--force`, the disk that fills mid-run is named as the logger's failure, no empty or
//! half-written file is left in place of a complete one, and what was flushed stays
//! readable (`hil summarize` works on it once there is room). Needs a small file system of
//! its own: a tmpfs mounted for the test (root); elsewhere it skips, saying why.
mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

/// A tmpfs of `size` mounted on a fresh folder for the test, unmounted on drop.
struct SmallDisk(PathBuf);

impl SmallDisk {
    fn mount(size: &str) -> Result<Self, String> {
        // SAFETY: plain getter.
        if unsafe { libc::geteuid() } != 0 {
            return Err("the tests do not run as root (cannot mount a small file system)".into());
        }
        let dir = out_dir("smalldisk");
        std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !o.status.success() {
            let _ = std::fs::remove_dir(&dir);
            return Err(format!("mount -t tmpfs refused here: {}", stderr(&o).trim()));
        }
        Ok(Self(dir))
    }

    fn grow(&self, size: &str) {
        let o = Command::new("mount").args(["-o", &format!("remount,size={size}")]).arg(&self.0).output().unwrap();
        assert!(o.status.success(), "remount: {}", stderr(&o));
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).output();
        let _ = std::fs::remove_dir(&self.0);
    }
}

fn files(dir: &Path) -> Vec<(String, u64)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().to_string(), e.metadata().unwrap().len()))
        .collect();
    v.sort();
    v
}

#[test]
fn a_disk_without_room_is_refused_and_one_that_fills_is_named_and_leaves_a_readable_record() {
    let disk = match SmallDisk::mount("1500k") {
        Ok(d) => d,
        Err(why) => {
            assert!(std::env::var("CI").map_or(true, |v| v != "true"), "CI=true but: {why}");
            println!("skipped: {why}");
            return;
        }
    };
    let out = disk.0.join("run");

    // refused before anything starts, both figures named
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "6"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("MiB free") && err.contains("needs about") && err.contains("--force"), "{err}");
    assert!(!out.exists(), "nothing written for a refused run");

    // --force: the disk fills during the run
    // (lockstep: what is tested is the disk, not this host's timing)
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "6", "--force"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("disk full"), "the cause is named:\n{err}");
    let listing = files(&out);
    println!("{listing:?}");
    for (name, len) in &listing {
        assert!(*len > 0, "an empty {name} left in the record: {listing:?}");
        assert!(
            !name.ends_with(".tmp") && !name.ends_with(".repairing") && !name.starts_with(".summary-reserve"),
            "a temporary file left: {listing:?}"
        );
    }
    let s = summary(&out);
    assert_eq!(s["failure"]["process"], "logger", "{s}");
    assert!(s["failure"]["how"].as_str().unwrap().contains("disk full"), "{s}");
    assert_eq!(s["end_reason"], "partial", "rebuilt from the rows flushed");
    assert_eq!(s["final_valve_voltage_v"], 0.0);
    let rows = ticks(&out).len() as u64;
    assert!(rows > 100 && s["ticks"].as_u64().unwrap() == rows, "{rows} rows, {s}");

    // once there is room, the record reads: summarize rebuilds it and repairs run.mcap
    disk.grow("64m");
    let o = Command::new(HIL).arg("summarize").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("rebuilt"), "{}", stderr(&o));
    assert_eq!(summary(&out)["ticks"].as_u64(), Some(rows));
    assert!(out.join("report.html").exists());
    if out.join("run.mcap").exists() {
        let bytes = std::fs::read(out.join("run.mcap")).unwrap();
        assert!(matches!(mcap::Summary::read(&bytes), Ok(Some(_))), "run.mcap indexed after summarize");
    }
}
