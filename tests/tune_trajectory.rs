//! `hil tune trajectory.*` on a live lockstep run: amplitude and frequency of the arctan-sine
//! change in one request at a chosen tick (params.csv holds both at that tick), the recorded
//! setpoints follow the C³ blend into the new profile, and the record re-simulates bit for
//! bit with `hil replay --closed-loop`; bad keys and values, a tick already published, and
//! a profile that cannot change (a sinestream) are refused.
mod common;

use std::process::{Command, Output};
use std::time::Duration;

use common::*;

fn setpoint(row: &std::collections::HashMap<String, String>) -> [f64; 4] {
    [f(row, "x_d_m"), f(row, "v_d_m_per_s"), f(row, "a_d_m_per_s2"), f(row, "j_d_m_per_s3")]
}

#[test]
fn a_lockstep_arctan_sine_tuned_at_a_chosen_tick_blends_there_and_re_simulates_bit_for_bit() {
    let out = out_dir("tune_traj");
    let domain = unique_domain("tune_traj");
    let mut run = spawn_lockstep(&domain, &out, 300, &[]);

    // refused before anything is sent: one line naming the key, exit 2
    let cases: [(&[&str], &str); 5] = [
        (&["trajectory.nope=1"], "unknown key trajectory.nope: the tunable keys of trajectory.kind = \"arctan_sine\""),
        (&["trajectory.amplitude_m=0.5"], "trajectory.amplitude_m: 0.5 is out of range"),
        (&["trajectory.frequency_hz=0"], "trajectory.frequency_hz: 0 is out of range"),
        (&["trajectory.frequency_hz=fast"], "not a number"),
        (&["trajectory.amplitude_m=0.01", "controller.circ.k1=2000"], "one change goes to one process"),
    ];
    let refused: Vec<Output> = std::thread::scope(|sc| {
        let runs: Vec<_> = cases.iter().map(|(args, _)| sc.spawn(|| tune(&domain, args))).collect();
        runs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for ((args, says), o) in cases.iter().zip(&refused) {
        assert_eq!(o.status.code(), Some(2), "{args:?}: {:?}", said(o));
        assert!(stderr(o).contains(says), "{args:?}: {:?}", said(o));
        assert_eq!(stderr(o).trim().lines().count(), 1, "{args:?}: {:?}", said(o));
    }
    // a tick already published is refused by the trajectory itself (exit 3), the run going on
    let o = tune(&domain, &["--at-tick", "1", "trajectory.amplitude_m=0.01"]);
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    assert!(stderr(&o).contains("tick 1 is published already (next "), "{:?}", said(&o));

    // two keys at a tick well ahead (further on if a slow start let the run pass it)
    let (mut at, mut ack) = (0, None);
    for ahead in [60_000, 120_000, 240_000] {
        at = monitor_ticks(&domain, Duration::from_secs(30)) + ahead;
        let o =
            tune(&domain, &["--at-tick", &at.to_string(), "trajectory.amplitude_m=0.015", "trajectory.frequency_hz=1"]);
        if o.status.code() == Some(3) && stderr(&o).contains("published already") {
            continue;
        }
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        ack = Some(String::from_utf8_lossy(&o.stdout).to_string());
        break;
    }
    let ack = ack.expect("the change was accepted");
    assert!(ack.contains("trajectory check: arctan_sine ("), "{ack}");
    assert!(ack.contains("blended over 4000 ticks (2.000 s)"), "one period of 0.5 Hz: {ack}");
    assert!(
        ack.contains(&format!(
            "accepted: trajectory.amplitude_m 0.02 → 0.015, trajectory.frequency_hz 0.5 → 1 from tick {at}"
        )),
        "{ack}"
    );
    assert!(run.wait().unwrap().success());

    let params = std::fs::read_to_string(out.join("params.csv")).unwrap();
    let rows: Vec<&str> = params.lines().collect();
    assert_eq!(rows.len(), 3, "only the accepted change: {params}");
    assert!(rows[1].starts_with(&format!("{at},trajectory.amplitude_m,0.02,0.015,tune/")), "{params}");
    assert!(rows[2].starts_with(&format!("{at},trajectory.frequency_hz,0.5,1,tune/")), "{params}");

    // ticks.csv: the scenario's profile up to tick at − 1, then the blend from `at`, bit for
    // bit what the generator gives for this change at this tick
    let s = hil_scenario::Scenario::from_toml(&std::fs::read_to_string(out.join("scenario.toml")).unwrap()).unwrap();
    let (bounds, t) = (s.motion_bounds(), s.timing.period_s());
    let mut plain = hil_trajectory::Generator::new(&s.trajectory, t, &bounds);
    let mut tuned = hil_trajectory::Generator::new(&s.trajectory, t, &bounds);
    let new = hil_trajectory::TrajectoryParams::ArctanSine { amplitude_m: 0.015, frequency_hz: 1.0 };
    let settled = tuned.retune(&new, at).unwrap();
    assert_eq!(settled, at + 4000);
    let recorded = ticks(&out);
    assert_eq!(recorded.len() as u64, s.ticks());
    for (k, row) in recorded.iter().enumerate() {
        let k = k as u64;
        let x = setpoint(row);
        let want = if k < at { plain.sample(k) } else { tuned.sample(k) };
        let want = [want.position_m, want.velocity_m_per_s, want.acceleration_m_per_s2, want.jerk_m_per_s3];
        assert_eq!(x.map(f64::to_bits), want.map(f64::to_bits), "tick {k}: x_d … x_d''' bit for bit");
    }
    // continuous through the blend: each signal steps between ticks by no more than its own
    // derivative's bound allows (those of the 0.02 m profile at the new 1 Hz, doubled)
    let (kk, w) = (2.0 * 0.02 / core::f64::consts::FRAC_PI_4, 2.0 * core::f64::consts::PI);
    let rate = [kk * w, 2.0 * kk * w * w, 4.0 * kk * w.powi(3), 8.0 * kk * w.powi(4)];
    for k in (at - 100)..(settled + 100) {
        let (a, b) = (setpoint(&recorded[k as usize - 1]), setpoint(&recorded[k as usize]));
        for d in 0..4 {
            assert!((b[d] - a[d]).abs() <= rate[d] * t, "tick {k}: signal {d} steps {} → {}", a[d], b[d]);
        }
        // and each derivative is the slope of the signal below it
        for d in 0..3 {
            let slope = (b[d] - a[d]) / t;
            let mid = 0.5 * (a[d + 1] + b[d + 1]);
            assert!((slope - mid).abs() <= rate[d + 1] * t, "tick {k}: d{} {slope} vs {mid}", d + 1);
        }
    }
    // after the blend: the new profile, 15 mm at 1 Hz (a period of 2000 ticks)
    let x: Vec<f64> = recorded[settled as usize..].iter().map(|r| f(r, "x_d_m")).collect();
    let peak = x[x.len() - 2000..].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!((peak - 0.015).abs() < 1e-6, "{peak}");
    let ups: Vec<usize> = (1..x.len()).filter(|&i| x[i - 1] < 0.0 && x[i] >= 0.0).collect();
    assert!(ups.len() > 10, "{}", ups.len());
    assert!(ups.windows(2).all(|p| p[1] - p[0] == 2000 || p[1] - p[0] == 1999 || p[1] - p[0] == 2001));

    // the tuned record re-simulates bit for bit, and replays open loop
    for extra in [&["--closed-loop"][..], &[][..]] {
        let o = Command::new(HIL).arg("replay").arg(&out).args(extra).output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{extra:?}: {:?}", said(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(&format!("applying the recorded parameter changes at ticks {at}")), "{text}");
        assert!(text.contains("identical: "), "{text}");
    }
    // without params.csv the re-simulation differs, at the tuned tick (the blend's first
    // point is the old profile up to rounding, so at or right after it)
    std::fs::rename(out.join("params.csv"), out.join("params.csv.away")).unwrap();
    let o = Command::new(HIL).args(["replay", "--closed-loop"]).arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    let differs: u64 = text.strip_prefix("differs: tick ").and_then(|t| t.split(' ').next()).unwrap().parse().unwrap();
    assert!(differs == at || differs == at + 1, "{text}");
    assert!(text.contains("setpoint."), "{text}");
    remove_domain(&domain);
}

#[test]
fn a_sinestream_run_refuses_a_change_with_the_reason() {
    let out = out_dir("tune_traj_ss");
    let domain = unique_domain("tune_traj_ss");
    let sets = ["trajectory.kind=\"sinestream\"", "trajectory.amplitude_m=0.001", "trajectory.frequencies_hz=[0.1]"];
    let mut run = spawn_lockstep(&domain, &out, 120, &sets.map(|k| ["--set", k]).concat());
    let o = tune(&domain, &["trajectory.amplitude_m=0.002"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(
        stderr(&o).contains("trajectory.kind = \"sinestream\" cannot change while running: its plan is the frequency response's measurement"),
        "{:?}",
        said(&o)
    );
    assert!(run.wait().unwrap().success());
    assert!(!out.join("params.csv").exists(), "nothing recorded");
    let _ = std::fs::remove_dir_all(&out);
    remove_domain(&domain);
}
