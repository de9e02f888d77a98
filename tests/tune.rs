//! `hil tune` on a live lockstep run: two keys at a chosen tick land there together (the
//! command changes from exactly that tick, params.csv holds both), an unstable change and
//! bad keys are refused with the run untouched, and the tuned record replays bit for bit.
mod common;

use std::process::{Command, Output, Stdio};
use std::time::Duration;

use common::*;

#[test]
fn a_lockstep_run_tuned_at_a_chosen_tick_changes_there_and_replays_bit_for_bit() {
    let out = out_dir("tune");
    let domain = unique_domain("tune");
    let mut run = spawn_lockstep(&domain, &out, 300, &[]);

    // refused before anything is sent, the run going on: one line naming the key, exit 2
    // (all at once: the run must not end first)
    let cases = [
        ("controller.circ.nope=1", "unknown key controller.circ.nope"),
        ("controller.circ.k1=-5", "controller.circ.k1: -5 is out of range"),
        ("controller.pi.kp=1", "a key of another law"),
        ("controller.valve_limit_v=5", "not tunable"),
        ("circ.k1=fast", "not a number"),
        ("controller.circ.k1=20000", "predicted unstable, the run keeps its gains; from 1800, up to 2470 keeps a 6 dB gain margin, and 6260 is the edge"),
    ];
    let refused: Vec<Output> = std::thread::scope(|sc| {
        let runs: Vec<_> = cases.iter().map(|(arg, _)| sc.spawn(|| tune(&domain, &[arg]))).collect();
        runs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for ((arg, says), o) in cases.iter().zip(&refused) {
        assert_eq!(o.status.code(), Some(2), "{arg}: {:?}", said(o));
        assert!(stderr(o).contains(says), "{arg}: {:?}", said(o));
        assert_eq!(stderr(o).trim().lines().count(), 1, "{arg}: {:?}", said(o));
    }

    // two keys at a tick well ahead (further on if a slow start let the run pass it)
    let (mut at, mut ack) = (0, None);
    for ahead in [60_000, 120_000, 240_000] {
        at = monitor_ticks(&domain, Duration::from_secs(30)) + ahead;
        let o = tune(&domain, &["--at-tick", &at.to_string(), "controller.circ.k1=2200", "circ.k2=700"]);
        if o.status.code() == Some(3) && stderr(&o).contains("answered already") {
            continue;
        }
        assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
        ack = Some(String::from_utf8_lossy(&o.stdout).to_string());
        break;
    }
    let ack = ack.expect("the change was accepted");
    assert!(ack.contains(&format!("from tick {at}")), "{ack}");
    assert!(ack.contains("controller.circ.k1 1800 → 2200, controller.circ.k2 600 → 700"), "{ack}");
    let none = unique_domain("none");
    let o = tune(&none, &["controller.circ.k1=2000"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));
    assert!(stderr(&o).contains("no run alive"), "{:?}", said(&o));
    let left = hil_interfaces::cleanup::inspect(&none).files;
    assert!(left.is_empty(), "asking an unknown domain leaves nothing behind: {left:?}");

    assert!(run.wait().unwrap().success());

    // a finished domain is refused
    let o = tune(&domain, &["controller.circ.k1=2000"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", said(&o));

    let params = std::fs::read_to_string(out.join("params.csv")).unwrap();
    let rows: Vec<&str> = params.lines().collect();
    assert_eq!(rows[0], "tick,key,old,new,who");
    assert_eq!(rows.len(), 3, "only the accepted change: {params}");
    assert!(rows[1].starts_with(&format!("{at},controller.circ.k1,1800,2200,tune/")), "{params}");
    assert!(rows[2].starts_with(&format!("{at},controller.circ.k2,600,700,tune/")), "{params}");

    // run.mcap: /hil/params holds both keys at the tick (log time at·T)
    let s = hil_scenario::Scenario::from_toml(&std::fs::read_to_string(out.join("scenario.toml")).unwrap()).unwrap();
    let bytes = std::fs::read(out.join("run.mcap")).unwrap();
    let mut recorded_changes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/hil/params" {
            let schema = &m.channel.schema.as_ref().unwrap().data;
            let v = hil_logger::read_message(&m.channel.message_encoding, schema, &m.data).unwrap();
            let key = v["key"].as_str().unwrap().to_string();
            recorded_changes.push((m.log_time, v["tick"].as_u64().unwrap(), key, v["old"].as_f64(), v["new"].as_f64()));
        }
    }
    let at_ns = at * s.timing.period_ns();
    assert_eq!(
        recorded_changes,
        [
            (at_ns, at, "controller.circ.k1".to_string(), Some(1800.0), Some(2200.0)),
            (at_ns, at, "controller.circ.k2".to_string(), Some(600.0), Some(700.0))
        ]
    );

    // ticks.csv: the untuned loop's commands up to tick at − 1, the tuned loop's from `at`
    let mut tuned = s.controller;
    (tuned.circ.k1, tuned.circ.k2) = (2200.0, 700.0);
    let limits = hil_controller_node::input_limits(&s);
    let mut plain = hil_sim::Sim::new(hil_sim::SimConfig::from(&s)).with_input_limits(limits);
    let mut sim = hil_sim::Sim::new(hil_sim::SimConfig::from(&s)).with_input_limits(limits);
    sim.retune(Some(at), tuned).unwrap();
    let recorded = ticks(&out);
    assert_eq!(recorded.len() as u64, s.ticks());
    let mut first_change = None;
    for (k, row) in recorded.iter().enumerate() {
        let u = f(row, "u_v").to_bits();
        assert_eq!(u, sim.step().u_v.to_bits(), "tick {k}: the tuned loop, bit for bit");
        if first_change.is_none() && u != plain.step().u_v.to_bits() {
            first_change = Some(k as u64);
        }
    }
    assert_eq!(first_change, Some(at), "the command changes from the tuned tick exactly");

    // every figure of report.html marks the change, listed below them
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains(&format!("tuned at tick {at}: controller.circ.k1 1800 → 2200, controller.circ.k2 600 → 700"))
    );
    assert_eq!(report.matches("parameter change\n</text>").count(), 4, "a marker in each of the four run figures");
    // and the tracking indices before and after it, over ticks.csv's z1
    let n = recorded.len();
    for (from, to) in [(0, at as usize), (at as usize, n)] {
        let z: Vec<f64> = recorded[from..to].iter().map(|r| f(r, "z1_m")).collect();
        let ix = hil_logger::TrackingIndices::of(&z).unwrap();
        let row = format!(
            "<tr><td>ticks {from}–{}</td><td>{:.5}</td><td>{:.5}</td><td>{:.5}</td></tr>",
            to - 1,
            ix.me_mm,
            ix.mu_mm,
            ix.sigma_mm
        );
        assert!(report.contains(&row), "{row}");
    }

    // summary.json: the change, and the indices over the stretches before and after it
    let summary: hil_logger::Summary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let tuning = summary.tuning.expect("a tuned run's summary has its tuning");
    assert_eq!(tuning.changes.len(), 1);
    assert_eq!((tuning.changes[0].tick, tuning.changes[0].keys.len()), (at, 2));
    assert_eq!(tuning.changes[0].keys[1].key, "controller.circ.k2");
    let spans: Vec<(u64, u64, bool)> = tuning.stretches.iter().map(|s| (s.from_tick, s.to_tick, s.late)).collect();
    assert_eq!(spans, [(0, at - 1, false), (at, n as u64 - 1, false)]);
    for (st, (from, to)) in tuning.stretches.iter().zip([(0, at as usize), (at as usize, n)]) {
        let z: Vec<f64> = recorded[from..to].iter().map(|r| f(r, "z1_m")).collect();
        let (want, got) = (hil_logger::TrackingIndices::of(&z).unwrap(), st.indices.unwrap());
        assert_eq!((got.me_mm, got.mu_mm, got.samples), (want.me_mm, want.mu_mm, want.samples));
        assert!((got.sigma_mm - want.sigma_mm).abs() <= 1e-12 * want.sigma_mm, "{got:?} {want:?}");
    }

    // the tuned record replays bit for bit, open and closed loop
    for extra in [&[][..], &["--closed-loop"][..]] {
        let o = Command::new(HIL).arg("replay").arg(&out).args(extra).output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{extra:?}: {:?}", said(&o));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(text.contains(&format!("applying the recorded parameter changes at ticks {at}")), "{text}");
        assert!(text.contains(&format!("identical: {} ", s.ticks())), "{text}");
    }
    // without params.csv the same record differs, at the tuned tick
    std::fs::rename(out.join("params.csv"), out.join("params.csv.away")).unwrap();
    let o = Command::new(HIL).arg("replay").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    assert!(String::from_utf8_lossy(&o.stdout).starts_with(&format!("differs: tick {at} ")), "{:?}", said(&o));
    remove_domain(&domain);
}

/// Real time: a change without `--at-tick` lands at the next tick the controller answers, the
/// answer's tick is the one params.csv records, and the tuned record replays open loop bit
/// for bit (without its params.csv it differs, not before that tick).
#[test]
fn a_realtime_run_is_tuned_at_the_tick_it_answers_and_its_record_replays_open_loop() {
    let out = out_dir("tune_rt");
    let domain = unique_domain("tune_rt");
    let mut run = Command::new(HIL)
        .args(["run", "--duration", "8", "--domain", &domain])
        .args(rt_priority())
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_ticks(&domain, 1000, Duration::from_secs(60));
    let o = tune(&domain, &["controller.circ.k3=150"]);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    let at: u64 = text.rsplit("from tick ").next().unwrap().trim().parse().unwrap();
    assert!(text.contains("controller.circ.k3 100 → 150"), "{text}");
    assert!(run.wait().unwrap().success());
    let params = std::fs::read_to_string(out.join("params.csv")).unwrap();
    assert!(params.lines().nth(1).unwrap().starts_with(&format!("{at},controller.circ.k3,100,150,")), "{params}");
    let replay = |dir: &std::path::Path| Command::new(HIL).arg("replay").arg(dir).output().unwrap();
    let o = replay(&out);
    assert_eq!(o.status.code(), Some(0), "{:?}", said(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("identical: "), "{:?}", said(&o));
    std::fs::remove_file(out.join("params.csv")).unwrap();
    let o = replay(&out);
    assert_eq!(o.status.code(), Some(3), "{:?}", said(&o));
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    let differs: u64 = text.strip_prefix("differs: tick ").and_then(|t| t.split(' ').next()).unwrap().parse().unwrap();
    assert!(differs >= at, "{text}");
    remove_domain(&domain);
}
