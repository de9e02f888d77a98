//! `hil replay`: records of the four processes fed back through the controller's core (open
//! loop) and the whole loop (closed loop), compared bit for bit; what-ifs; refused records.
mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::*;

fn replay(dir: &Path, args: &[&str]) -> Output {
    Command::new(HIL).arg("replay").arg(dir).args(args).output().expect("hil replay runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// Exit code and stdout + stderr, for assertion messages.
fn said(o: &Output) -> (Option<i32>, String) {
    (o.status.code(), format!("{}{}", stdout(o), stderr(o)))
}

fn record(tag: &str, args: &[&str]) -> std::path::PathBuf {
    let out = out_dir(tag);
    let o = hil_run(&out, args);
    assert!(out.join("ticks.csv").exists(), "{}", stderr(&o));
    out
}

#[test]
fn a_lockstep_record_replays_bit_for_bit_open_and_closed_loop_from_either_file() {
    let out = record("ls", &["--mode", "lockstep", "--duration", "1"]);
    for source in [&[][..], &["--from-csv"][..]] {
        let o = replay(&out, source);
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        assert!(stdout(&o).starts_with("identical: 2000 commands of circ over ticks 0–1999"), "{:?}", said(&o));
        let o = replay(&out, &[&["--closed-loop"][..], source].concat());
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        assert!(stdout(&o).starts_with("identical: 2000 ticks of the lockstep record"), "{:?}", said(&o));
    }
    assert!(!out.join("replay.html").exists(), "a determinism check writes nothing");

    // one command changed in the last bit: named at its tick and field, exit 3, both loops
    let text = std::fs::read_to_string(out.join("ticks.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let col = lines[0].split(',').position(|c| c == "u_v").unwrap();
    let mut cells: Vec<String> = lines[1235].split(',').map(String::from).collect();
    let u: f64 = cells[col].parse().unwrap();
    cells[col] = f64::from_bits(u.to_bits() + 1).to_string();
    lines[1235] = cells.join(",");
    std::fs::write(out.join("ticks.csv"), lines.join("\n") + "\n").unwrap();
    for extra in [&[][..], &["--closed-loop"][..]] {
        let o = replay(&out, &[&["--from-csv"][..], extra].concat());
        assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
        assert!(stdout(&o).starts_with("differs: tick 1234 command.valve_voltage_v"), "{:?}", said(&o));
    }
    // run.mcap still holds the original
    assert_eq!(replay(&out, &[]).status.code(), Some(0));

    // a JSON-encoded run.mcap: its floats read back to the same bits
    let json = record("json", &["--mode", "lockstep", "--duration", "1", "--set", "logger.mcap_encoding=json"]);
    for extra in [&[][..], &["--closed-loop"][..]] {
        let o = replay(&json, extra);
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        assert!(stdout(&o).starts_with("identical: 2000 "), "{:?}", said(&o));
    }
}

#[test]
fn a_what_if_with_another_law_differs_and_says_where() {
    let out = record("whatif", &["--mode", "lockstep", "--duration", "0.5"]);
    let o = replay(&out, &["--controller", "pi"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    let text = stdout(&o);
    assert!(text.starts_with("what-if pi on the circ record (run.mcap): 1000 commands,"), "{text}");
    let (_, after) = text.split_once("max |Δu| = ").unwrap();
    let du: f64 = after.split(' ').next().unwrap().parse().unwrap();
    assert!(du > 0.0, "{text}");
    let html = std::fs::read_to_string(out.join("replay.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("what-if (pi)"), "the figures are written");
    // the recorded law and gains as a what-if: nothing differs
    let plot = out.join("same.html");
    let o = replay(&out, &["--controller", "circ", "--plot", plot.to_str().unwrap()]);
    assert!(stdout(&o).contains("1000 commands, 0 differ; max |Δu| = 0.000000 V"), "{:?}", said(&o));
    assert!(plot.exists());
    // a gain changed: differs, and refused when out of range, naming the key
    let o = replay(&out, &["--set", "controller.circ.k1=1"]);
    assert!(stdout(&o).contains("1000 commands, 1000 differ"), "{:?}", said(&o));
    let o = replay(&out, &["--set", "controller.circ.nope=1"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains("controller.circ.nope"), "{:?}", said(&o));
}

#[test]
fn a_realtime_record_replays_open_loop_bit_for_bit_and_closed_loop_up_to_its_first_miss() {
    let out = record("rt", &["--duration", "1"]);
    for source in [&[][..], &["--from-csv"][..]] {
        let o = replay(&out, source);
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        assert!(stdout(&o).starts_with("identical: "), "{:?}", said(&o));
    }
    let rows = ticks(&out);
    let first_miss = rows.iter().find(|r| r["deadline_miss"] == "1").map(|r| r["tick"].clone());
    let o = replay(&out, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    let text = stdout(&o);
    match first_miss {
        None => assert!(text.starts_with("identical: 2000 ticks of the realtime record"), "{text}"),
        Some(k) => {
            assert!(text.starts_with("identical up to the first deadline miss"), "{text}");
            assert!(text.contains(&format!("diverges at tick {k} ")), "{text}");
            assert!(text.contains(&format!("cause: deadline miss at tick {k}: ")), "{text}");
        }
    }
}

#[test]
fn a_partial_record_or_one_without_run_mcap_is_refused_in_one_line() {
    let out = record("bad", &["--mode", "lockstep", "--duration", "0.2", "--set", "logger.mcap=false"]);
    let o = replay(&out, &[]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    let err = stderr(&o);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("run.mcap") && err.contains("--from-csv"), "{err}");
    assert_eq!(replay(&out, &["--from-csv"]).status.code(), Some(0));

    // a torn last line (the logger killed mid-write)
    let text = std::fs::read_to_string(out.join("ticks.csv")).unwrap();
    std::fs::write(out.join("ticks.csv"), &text[..text.len() - 5]).unwrap();
    let o = replay(&out, &["--from-csv", "--controller", "pi"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    let err = stderr(&o);
    assert!(err.lines().count() == 1 && err.contains("torn"), "{err}");
    assert!(!out.join("replay.html").exists(), "nothing written");

    // a run.mcap without its index (the logger was killed)
    let ok = record("cut", &["--mode", "lockstep", "--duration", "0.2"]);
    let bytes = std::fs::read(ok.join("run.mcap")).unwrap();
    std::fs::write(ok.join("run.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    let o = replay(&ok, &[]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains("hil summarize"), "{:?}", said(&o));

    // not a run folder; a what-if in closed loop
    let o = replay(&out.join("nothing"), &[]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    let o = replay(&ok, &["--closed-loop", "--controller", "pi"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
}

#[test]
fn records_of_the_daq_bridge_replay_open_loop_and_in_closed_loop_when_the_plant_is_the_model() {
    // counts calibrated by the bridge, as from a rig: the controller's inputs are in the record
    let counts = record(
        "udpc",
        &["--mode", "lockstep", "--duration", "0.5", "--set", "plant.io=udp", "--set", "plant.io.encoding=counts"],
    );
    let o = replay(&counts, &[]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stdout(&o).starts_with("identical: 1000 commands"), "{:?}", said(&o));
    let o = replay(&counts, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains("plant.io.encoding"), "{:?}", said(&o));
    // SI readings from the emulated device: the in-process plant's, bit for bit
    let si = record("udps", &["--mode", "lockstep", "--duration", "0.5", "--set", "plant.io=udp"]);
    let o = replay(&si, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stdout(&o).starts_with("identical: 1000 ticks"), "{:?}", said(&o));
}

#[test]
fn a_record_that_ended_on_a_fault_replays_to_the_same_end() {
    let out = record("nan", &["--mode", "lockstep", "--duration", "1", "--set", "faults.sensor_nan_at_tick=700"]);
    for source in [&[][..], &["--from-csv"][..]] {
        let o = replay(&out, source);
        assert!(o.status.code() == Some(0) && stdout(&o).starts_with("identical: 701 commands"), "{:?}", said(&o));
        let o = replay(&out, &[&["--closed-loop"][..], source].concat());
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        assert!(
            stdout(&o).contains("701 ticks") && stdout(&o).contains("both ending non_finite at tick 700"),
            "{:?}",
            said(&o)
        );
    }
    // a record that says it ended otherwise is not the re-simulation
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    std::fs::write(out.join("summary.json"), text.replace("\"non_finite\"", "\"envelope\"")).unwrap();
    let o = replay(&out, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    assert!(stdout(&o).starts_with("differs: tick 700 end of run: recorded envelope"), "{:?}", said(&o));
}

#[test]
fn a_record_whose_logger_lost_commands_is_not_checked_bit_for_bit() {
    let out = record("lost", &["--mode", "lockstep", "--duration", "0.2"]);
    let text = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["samples"]["command"]["lost"] = 3.into();
    std::fs::write(out.join("summary.json"), serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let o = replay(&out, &[]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains("lost 3"), "{:?}", said(&o));
    let o = replay(&out, &["--controller", "pi"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stderr(&o).contains("warning: the logger lost 3"), "{:?}", said(&o));
}

/// A Ruckig run retargeted on line — `hil target`, then `hil tune` at a tick ahead with a
/// new v_max, then a v_max below the motion that the trajectory refuses at its tick — holds
/// the two accepted retargets in its record and re-simulates bit for bit with them.
#[test]
fn a_run_retargeted_on_line_records_its_retargets_and_replays_bit_for_bit_open_and_closed_loop() {
    let out = out_dir("retarget");
    let domain = unique_domain("retarget");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/point-to-point.toml");
    let mut run = spawn_lockstep(&domain, &out, 120, &["--scenario", scenario]);
    let o = Command::new(HIL).args(["target", "--domain", &domain, "0.005"]).output().unwrap();
    assert!(o.status.success(), "{:?}", said(&o));
    let first: u64 = stdout(&o).rsplit("setpoint tick ").next().unwrap().trim().parse().unwrap();
    // `hil tune --at-tick` at least `min` and before `max`, further ahead if the run passed it
    let ahead = |min: u64, max: u64, keys: &[&str]| -> (u64, Output) {
        for margin in [15_000, 30_000, 60_000] {
            let at = min.max(monitor_ticks(&domain, std::time::Duration::from_secs(30)) + margin);
            assert!(at < max, "the run outpaced the test: tick {at} is not before {max}");
            let at_s = at.to_string();
            let o = tune(&domain, &[&["--at-tick", at_s.as_str()], keys].concat());
            if !(o.status.code() == Some(3) && stderr(&o).contains("published already")) {
                return (at, o);
            }
        }
        panic!("the run outpaced every tick asked for");
    };
    // from rest (the first move of 25 mm at most is over in 2000 ticks): 35 mm at 1 mm/s, 35 s
    let slow = ["trajectory.target_m=-0.03", "trajectory.max_velocity_m_per_s=0.001"];
    let (second, o) = ahead(first + 4000, 200_000, &slow);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stdout(&o).contains(&format!("from tick {second}")), "{:?}", said(&o));
    // mid-move at 1 mm/s, a v_max of 0.5 mm/s cannot hold: refused at its tick, not recorded
    let slower = ["trajectory.target_m=-0.03", "trajectory.max_velocity_m_per_s=0.0005"];
    let (third, o) = ahead(second + 2000, second + 60_000, &slower);
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    let why = format!(
        "refused: at tick {third}: trajectory.max_velocity_m_per_s: 0.0005 is below the motion (v -0.0010, peak -0.0010 m/s)"
    );
    assert_eq!(stderr(&o).trim(), why, "{:?}", said(&o));
    assert!(run.wait().unwrap().success());
    // recorded: params.csv rows with the old values of the motion then
    let csv = std::fs::read_to_string(out.join("params.csv")).unwrap();
    let rows: Vec<String> = csv.lines().skip(1).map(|l| l.split(',').take(4).collect::<Vec<_>>().join(",")).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    // the first retarget's old target: the waypoint the program was moving to or holding then
    let waypoint =
        ["0.02", "-0.01", "0"].into_iter().find(|w| rows[0] == format!("{first},trajectory.target_m,{w},0.005"));
    assert!(waypoint.is_some(), "{csv}");
    assert_eq!(rows[1], format!("{second},trajectory.target_m,0.005,-0.03"), "{csv}");
    assert_eq!(rows[2], format!("{second},trajectory.max_velocity_m_per_s,0.1,0.001"), "{csv}");
    assert_eq!(summary(&out)["tuning"]["changes"].as_array().unwrap().len(), 2);
    let t = ticks(&out);
    let v_max = t[second as usize..].iter().map(|r| f(r, "v_d_m_per_s").abs()).fold(0.0, f64::max);
    assert!(v_max <= 0.001 * (1.0 + 1e-9), "{v_max}");
    let o = replay(&out, &[]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stdout(&o).contains(&format!("applying the recorded parameter changes at ticks {first}, {second}")));
    assert!(stdout(&o).contains("identical: 240000 commands"), "{:?}", said(&o));
    let o = replay(&out, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(stdout(&o).contains("identical: 240000 ticks"), "{:?}", said(&o));
    // without the record of the retargets the re-simulation parts at the first one's tick
    std::fs::remove_file(out.join("params.csv")).unwrap();
    let o = replay(&out, &["--closed-loop"]);
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    assert!(stdout(&o).starts_with(&format!("differs: tick {first} setpoint.")), "{first} {:?}", said(&o));
    assert!(stdout(&o).contains("has no params.csv: if the run was changed while it ran"), "{:?}", said(&o));
    remove_domain(&domain);
}
