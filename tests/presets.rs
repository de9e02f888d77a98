//! The `realistic` preset file really applies every uncertainty it lists: each one taken
//! alone from the file into the nominal scenario changes the closed-loop response.
use hil_scenario::Scenario;
use hil_sim::Sim;

fn response(s: &Scenario) -> Vec<(f64, f64)> {
    let mut sim = Sim::new(hil_sim::SimConfig::from(s));
    (0..2000).map(|_| sim.step()).map(|t| (t.x_m, t.u_v)).collect()
}

#[test]
fn every_realistic_uncertainty_alone_changes_the_response() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/realistic.toml");
    let realistic = Scenario::load(Some(std::path::Path::new(path)), &[]).unwrap();
    let nominal = Scenario::default();
    let base = response(&nominal);
    let r = &realistic;
    type Apply<'a> = Box<dyn Fn(&mut Scenario) + 'a>;
    let one_at_a_time: Vec<(&str, Apply)> = vec![
        (
            "viscous friction +10 %",
            Box::new(|s| s.uncertainty.viscous_friction_deviation = r.uncertainty.viscous_friction_deviation),
        ),
        (
            "bulk modulus −15 %",
            Box::new(|s| s.uncertainty.bulk_modulus_deviation = r.uncertainty.bulk_modulus_deviation),
        ),
        ("Coulomb + Stribeck friction", Box::new(|s| s.uncertainty.friction = r.uncertainty.friction)),
        (
            "leakage error C_t,extra",
            Box::new(|s| s.uncertainty.leakage_extra_m3_per_s_pa = r.uncertainty.leakage_extra_m3_per_s_pa),
        ),
        (
            "leakage error Q_bias",
            Box::new(|s| s.uncertainty.leakage_bias_m3_per_s = r.uncertainty.leakage_bias_m3_per_s),
        ),
        ("quantised, noisy sensors", Box::new(|s| s.sensor = r.sensor)),
        ("estimated velocity", Box::new(|s| s.controller.velocity = r.controller.velocity)),
    ];
    assert_ne!(realistic, nominal);
    for (name, apply) in one_at_a_time {
        let mut s = nominal.clone();
        apply(&mut s);
        assert_ne!(s, nominal, "{name}: the preset does not set it");
        let resp = response(&s);
        let diff = base.iter().zip(&resp).map(|(a, b)| (a.0 - b.0).abs()).fold(0.0, f64::max);
        assert!(diff > 1e-9, "{name} alone left the position unchanged (max difference {diff:e} m)");
    }
}
