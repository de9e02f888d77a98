//! The paper-rig preset and `hil fit`: the preset ranks the five controllers as the paper's
//! experiment did, the fit recovers plant values from tables made with them, and the gain
//! check predicts what slow spool dynamics do.
mod common;

use std::process::Command;

use common::*;
use hil_scenario::Scenario;

const PAPER_RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/paper-rig.toml");

/// The paper's ME of Tables 2–4, rows RFC, PI, FLC, VFPI, CIRC.
const PAPER_ME: [[f64; 5]; 3] = [
    [0.6356, 0.4667, 0.1942, 0.1122, 0.0582],
    [1.4281, 1.1132, 0.4634, 0.2465, 0.1969],
    [0.1434, 0.0241, 0.0513, 0.0096, 0.0084],
];

fn order(v: &[f64]) -> Vec<usize> {
    let mut i: Vec<usize> = (0..v.len()).collect();
    i.sort_by(|a, b| v[*a].total_cmp(&v[*b]));
    i
}

fn compare(out: &std::path::Path, args: &[&str]) -> serde_json::Value {
    let o = Command::new(HIL).arg("compare").args(args).arg("--out").arg(out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap()
}

fn me_table(v: &serde_json::Value) -> Vec<Vec<f64>> {
    v["tables"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["cells"].as_array().unwrap().iter().map(|c| c["me_mm"].as_f64().unwrap()).collect())
        .collect()
}

/// Through the four processes in lockstep: the exact ME ranking of the paper in all three
/// tables, ≥ 12 of the 15 MEs within ±40 % of the paper's, and every value equal to the
/// in-process loop's (what `hil fit` optimised) up to the JSON round trip.
#[test]
fn the_paper_rig_ranks_the_five_controllers_as_the_paper() {
    let out = out_dir("paperrig");
    let v = compare(&out, &["--scenario", PAPER_RIG]);
    let me = me_table(&v);
    let mut within = 0;
    for (t, row) in me.iter().enumerate() {
        println!("table {}: ours {row:?} paper {:?}", t + 2, PAPER_ME[t]);
        assert_eq!(order(row), order(&PAPER_ME[t]), "table {}: {row:?}", t + 2);
        within += row.iter().zip(PAPER_ME[t]).filter(|(o, p)| (**o / p - 1.0).abs() <= 0.4).count();
    }
    println!("{within} of 15 MEs within ±40 % of the paper's");
    assert!(within >= 12, "{within}");
    // the processes computed what the in-process loop computes
    for (t, table) in v["tables"].as_array().unwrap().iter().enumerate() {
        for (c, cell) in table["cells"].as_array().unwrap().iter().enumerate() {
            let me = in_process_me_m(cell["scenario"].as_str().unwrap());
            // equal bits; the JSON reader may round the last digit (1 ulp)
            let recorded = me_table(&v)[t][c];
            assert!((me * 1e3 - recorded).abs() <= 4.0 * f64::EPSILON * recorded, "table {} cell {c}", t + 2);
        }
    }
    // and the tables say which law each name is
    let laws = v["laws"].as_array().unwrap();
    assert!(laws.iter().any(|l| l[0] == "RFC" && l[1].as_str().unwrap().contains("no integral")), "{laws:?}");
}

/// The preset's header names the command that made it, and its fitted keys are set.
#[test]
fn the_paper_rig_preset_records_its_fit() {
    let text = std::fs::read_to_string(PAPER_RIG).unwrap();
    assert!(text.lines().any(|l| l.starts_with("#   hil fit ")), "{text}");
    let s = Scenario::load(Some(std::path::Path::new(PAPER_RIG)), &[]).unwrap();
    assert!(s.uncertainty.flow_gain_deviation < 0.0);
    assert!(s.uncertainty.valve_leakage_m3_per_s_pa > 0.0);
    assert!(!s.plant.valve.enabled(), "the rig's valve is fast: no spool states");
}

/// Tables made with known plant values (through the processes) are fitted back to them from
/// another start.
#[test]
fn fit_recovers_known_values_from_tables_generated_with_them() {
    let out = out_dir("fitgen");
    let known =
        ["--set", "uncertainty.flow_gain_deviation=-0.12", "--set", "uncertainty.valve_leakage_m3_per_s_pa=2e-12"];
    let mut args = vec!["--durations", "4,2,10"];
    args.extend(known);
    compare(&out, &args);
    let scenario_out = out.join("fitted.toml");
    let run = |seed: &str, iters: &str| {
        let o = Command::new(HIL)
            .args([
                "fit",
                "--target",
                out.join("compare.json").to_str().unwrap(),
                "--durations",
                "4,2,10",
                "--indices",
                "me,mu",
                "--param",
                "uncertainty.flow_gain_deviation=-0.3..0@-0.05",
                "--param",
                "uncertainty.valve_leakage_m3_per_s_pa=1e-13..1e-11@5e-13",
                "--max-iters",
                iters,
                "--seed",
                seed,
                "--out",
            ])
            .arg(&scenario_out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let stdout = String::from_utf8_lossy(&o.stdout).to_string();
        println!("{stdout}");
        (stdout, Scenario::load(Some(&scenario_out), &[]).unwrap())
    };
    let (text, s) = run("3", "40");
    let u = s.uncertainty;
    assert!((u.flow_gain_deviation + 0.12).abs() < 0.005, "{}", u.flow_gain_deviation);
    assert!((u.valve_leakage_m3_per_s_pa / 2e-12 - 1.0).abs() < 0.1, "{}", u.valve_leakage_m3_per_s_pa);
    assert!(text.contains("objective J = ") && text.contains("fitted values:"), "{text}");
    // deterministic for a given seed (a short fit, twice)
    let (a, sa) = run("5", "4");
    let (b, sb) = run("5", "4");
    assert_eq!((a, sa), (b, sb));
}

/// With a slow spool the gain check refuses CIRC at the paper's gains and names the spool;
/// with a fast one it passes.
#[test]
fn check_gains_predicts_the_spool_induced_instability() {
    let check = |hz: &str| {
        Command::new(HIL)
            .args(["check-gains", "--set", &format!("plant.valve.natural_frequency_hz={hz}")])
            .output()
            .unwrap()
    };
    let slow = check("150");
    let text = String::from_utf8_lossy(&slow.stdout);
    println!("{text}");
    assert_eq!(slow.status.code(), Some(3), "{text}");
    assert!(text.contains("x_s"), "{text}");
    let fast = check("2000");
    assert!(fast.status.success(), "{}", String::from_utf8_lossy(&fast.stdout));
}
