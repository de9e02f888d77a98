//! A law the paper does not have (the registry's example, `pdff`) works everywhere a
//! built-in does: a lockstep run through the four processes (what the in-process loop
//! computes, to the last digit JSON keeps), `hil compare --controllers` beside CIRC, and
//! `hil check-gains`.
mod common;

use std::process::Command;

use common::*;

#[test]
fn the_example_law_runs_in_lockstep_as_the_in_process_loop_computes() {
    let out = out_dir("pdff");
    let o = hil_run(&out, &["--mode", "lockstep", "--duration", "4", "--set", "controller.kind=pdff"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("gain check (PD-FF)"), "{}", stderr(&o));
    let s = summary(&out);
    assert_eq!(s["end_reason"], "completed", "{s}");
    let recorded = s["tracking"]["me_mm"].as_f64().unwrap();
    let scenario = std::fs::read_to_string(out.join("scenario.toml")).unwrap();
    assert!(scenario.contains("kind = \"pdff\"") && scenario.contains("[controller.pdff]"), "{scenario}");
    let me = in_process_me_m(&scenario) * 1e3;
    println!("PD-FF, 20 mm 0.5 Hz nominal: ME {recorded:.4} mm through the processes, {me:.4} mm in process");
    assert!((me - recorded).abs() <= 4.0 * f64::EPSILON * recorded, "{me} vs {recorded}");
}

#[test]
fn compare_takes_any_registered_law_beside_the_papers() {
    let out = out_dir("compare-pdff");
    let o = Command::new(HIL)
        .args(["compare", "--controllers", "circ,pdff", "--durations", "4,2,10", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.lines().any(|l| l.starts_with("PD-FF") && l.contains("(    –     )")), "{text}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    let laws: Vec<&str> = v["laws"].as_array().unwrap().iter().map(|l| l[0].as_str().unwrap()).collect();
    assert_eq!(laws, ["CIRC", "PD-FF"]);
    for t in v["tables"].as_array().unwrap() {
        let cells = t["cells"].as_array().unwrap();
        assert_eq!(cells.len(), 2);
        let (circ, pdff) = (&cells[0], &cells[1]);
        assert!(circ["paper_mm"].is_array() && circ["paper_rank"] == serde_json::json!([1, 1, 1]), "{circ}");
        assert!(pdff["paper_mm"].is_null() && pdff["paper_rank"].is_null(), "{pdff}");
        assert!(pdff["me_mm"].as_f64().unwrap() > 0.0 && pdff["end_reason"] == "completed", "{pdff}");
        // one paper controller: no ranking to compare with the paper's
        assert!(t["ranking_matches_paper"].is_null() && t["best_matches_paper"].is_null(), "{t}");
        assert_eq!(circ["rank_among_paper"], serde_json::json!([1, 1, 1]));
        assert!(pdff["rank_among_paper"].is_null());
    }
    let o = Command::new(HIL).args(["compare", "--controllers", "circ,mine"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("unknown controller 'mine'") && stderr(&o).contains("pdff"), "{}", stderr(&o));
}

#[test]
fn check_gains_analyses_the_example_law_from_its_step() {
    let o = Command::new(HIL).args(["check-gains", "--set", "controller.kind=pdff", "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["controller"], "PD-FF");
    assert_eq!(v["stable"], true, "{v}");
    assert!(v["lambda_eigenvalues"].is_null(), "Theorem 1 is CIRC's");
    // the figures docs/src/laws.md prints
    let rho = v["spectral_radius"].as_f64().unwrap();
    let hi = v["stable_scale_max"].as_f64().unwrap();
    assert!((rho - 0.958897).abs() < 1e-6 && (hi - 20.5684).abs() < 1e-4, "{rho} {hi}");
    // a law without state: the loop is the plant, u(k−1) and (estimated velocity) nothing else
    let states: Vec<&str> = v["states"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
    assert_eq!(states, ["position", "velocity", "load_pressure", "previous_command"]);
    // without the load-pressure feedback the hydraulic resonance is unstable, as the docs say
    let o = Command::new(HIL)
        .args(["check-gains", "--set", "controller.kind=pdff", "--set", "controller.pdff.kl_v_per_pa=0", "--json"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rho = v["spectral_radius"].as_f64().unwrap();
    let m = &v["modes"][0];
    println!("PD-FF without k_L: ρ = {rho:.6}, {} Hz", m["frequency_hz"]);
    assert!(v["stable"] == false && (rho - 1.026).abs() < 5e-4, "{rho}");
    assert!((m["frequency_hz"].as_f64().unwrap() - 172.0).abs() < 2.0, "{m}");
    let o = Command::new(HIL).args(["check-gains", "--set", "controller.kind=pdff"]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("Theorem 1 does not apply to PD-FF") && text.contains("law's own step"), "{text}");
}

/// The laws page shows code that exists: every `{{#include file:anchor}}` names a file with
/// that anchor (mdBook renders the excerpt from it).
#[test]
fn the_laws_page_includes_the_tested_code() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let page = std::fs::read_to_string(root.join("docs/src/laws.md")).unwrap();
    let mut n = 0;
    for part in page.split("{{#include ").skip(1) {
        let spec = &part[..part.find("}}").unwrap()];
        let (file, anchor) = spec.split_once(':').unwrap();
        let code = std::fs::read_to_string(root.join("docs/src").join(file)).unwrap();
        assert!(
            code.contains(&format!("ANCHOR: {anchor}")) && code.contains(&format!("ANCHOR_END: {anchor}")),
            "{file} has no anchor {anchor}"
        );
        n += 1;
    }
    assert_eq!(n, 3);
}
