//! Exit codes of the launcher's subcommands as the README lists them: 2 invalid input,
//! 1 I/O and other errors (3, a failed run, is covered where runs fail).
mod common;

use std::process::Command;

use common::*;

fn hil(args: &[&str]) -> std::process::Output {
    Command::new(HIL).args(args).output().expect("hil runs")
}

#[test]
fn compare_refuses_bad_input_with_2_and_fails_on_io_with_1() {
    for args in
        [&["compare", "--durations", "1,2"][..], &["compare", "--mode", "realtime"], &["compare", "--duration", "3"]]
    {
        let o = hil(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).starts_with("error: --"), "{args:?}: {}", stderr(&o));
    }
    // an output folder that cannot be created: every run and the tables' files fail on I/O
    let o = hil(&["compare", "--durations", "4,2,10", "--jobs", "1", "--out", "/dev/null/compare"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("/dev/null/compare"), "{}", stderr(&o));
}

#[test]
fn bench_and_target_refuse_bad_options_with_2() {
    let o = hil(&["bench", "--seconds", "0"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("error: bench: --seconds"), "{}", stderr(&o));
    let o = hil(&["target", "--domain", &unique_domain("target"), "0.01", "--limits", "1,2"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--limits"), "{}", stderr(&o));
}
