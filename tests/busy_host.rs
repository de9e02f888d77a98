//! A user's machine is never idle: `hil compare` (15 lockstep runs through the four
//! processes) beside two CPU-bound processes of another program, one per core of a small
//! host. Every run completes, and every table cell is what the in-process loop (the idle
//! host's result, bit for bit) computes: a busy host slows lockstep down, it never ends a
//! run or changes a result.
mod common;

use std::process::{Child, Command, Stdio};

use common::*;

/// Two busy loops at the normal priority (another program's), stopped on drop.
struct Hogs(Vec<Child>);

impl Hogs {
    fn start(n: usize) -> Self {
        Self(
            (0..n)
                .map(|_| {
                    Command::new("sh")
                        .args(["-c", "while :; do :; done"])
                        .stdin(Stdio::null())
                        .stdout(Stdio::null())
                        .spawn()
                        .expect("sh runs")
                })
                .collect(),
        )
    }
}

impl Drop for Hogs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn compare_beside_two_busy_loops_completes_every_run_with_the_idle_hosts_tables() {
    let out = out_dir("busy");
    let hogs = Hogs::start(2);
    let t = std::time::Instant::now();
    let o = Command::new(HIL).args(["compare", "--durations", "4,2,20", "--out"]).arg(&out).output().unwrap();
    let wall = t.elapsed();
    drop(hogs);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let mut cells = 0;
    let (mut waited_s, mut long_waits) = (0.0, 0);
    for table in v["tables"].as_array().unwrap() {
        for cell in table["cells"].as_array().unwrap() {
            cells += 1;
            assert_eq!(cell["end_reason"], "completed", "{}", cell["out_dir"]);
            assert_eq!(cell["samples_lost"], 0, "{}", cell["out_dir"]);
            let run = summary(std::path::Path::new(cell["out_dir"].as_str().unwrap()));
            for sv in run["services"].as_array().unwrap() {
                waited_s += sv["delivery_wait_s"].as_f64().unwrap_or(0.0);
                long_waits += sv["delivery_long_waits"].as_u64().unwrap_or(0);
            }
            // the idle host's answer: the in-process loop of the same scenario
            let me = in_process_me_m(cell["scenario"].as_str().unwrap());
            let recorded = cell["me_mm"].as_f64().unwrap();
            assert!((me * 1e3 - recorded).abs() <= 4.0 * f64::EPSILON * recorded, "{}: {recorded} mm", cell["out_dir"]);
        }
    }
    assert_eq!(cells, 15);
    println!(
        "15 runs beside two busy loops in {:.1} s; their sends waited {waited_s:.2} s in all for a full \
         subscriber, {long_waits} times past logger.stall_ms for a starved one",
        wall.as_secs_f64()
    );
}
