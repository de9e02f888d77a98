//! The point-to-point preset with CIRC on the realistic plant, raw Ruckig against the
//! default jerk-continuous setpoint (`trajectory.smoothing_s`): tracking indices ME, μ, σ
//! (eqs 31–33, z_1 = measured − desired position) and the largest tick-to-tick step of the
//! control input. The paper's controller gives a continuously differentiable input when
//! x_d is C³ (Assumption 1); a jerk step in x_d shows up as a step of u through α̇_2c.
//! Also on the realistic plant with ideal sensors and on the nominal plant, where the second
//! difference of u isolates the steps (the first difference is mostly u's slope).
use std::path::Path;

use hil_scenario::Scenario;
use hil_sim::Sim;

struct Figures {
    me_mm: f64,
    mu_mm: f64,
    sigma_mm: f64,
    max_du_v: f64,
    /// max |u(k+1) − 2u(k) + u(k−1)|: O(T²) for a C¹ input, the size of a step otherwise.
    max_d2u_v: f64,
}

fn run(overrides: &[&str]) -> Figures {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/point-to-point.toml");
    let s = Scenario::load(Some(&file), &overrides.iter().map(|o| o.to_string()).collect::<Vec<_>>()).unwrap();
    let n = s.ticks() as usize;
    let window = (s.window_s() / s.timing.period_s()).round() as usize;
    let mut sim = Sim::new(hil_sim::SimConfig::from(&s));
    let (mut z, mut u) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let t = sim.step();
        z.push((t.x_meas_m - t.x_d_m).abs());
        u.push(t.u_v);
    }
    let z = &z[n - window.min(n)..];
    let mu = z.iter().sum::<f64>() / z.len() as f64;
    let var = z.iter().map(|e| (e - mu).powi(2)).sum::<f64>() / z.len() as f64;
    Figures {
        me_mm: z.iter().fold(0.0f64, |m, e| m.max(*e)) * 1e3,
        mu_mm: mu * 1e3,
        sigma_mm: var.sqrt() * 1e3,
        max_du_v: u.windows(2).map(|w| (w[1] - w[0]).abs()).fold(0.0, f64::max),
        max_d2u_v: u.windows(3).map(|w| (w[2] - 2.0 * w[1] + w[0]).abs()).fold(0.0, f64::max),
    }
}

#[test]
fn the_jerk_continuous_setpoint_shrinks_the_largest_input_step() {
    let nominal = [
        "uncertainty.viscous_friction_deviation=0",
        "uncertainty.bulk_modulus_deviation=0",
        "uncertainty.leakage_extra_m3_per_s_pa=0",
        "uncertainty.leakage_bias_m3_per_s=0",
        "uncertainty.friction.enabled=false",
        "sensor.ideal=true",
        "controller.velocity.use_sensor=true",
    ];
    for (label, extra) in [
        ("realistic plant", &[][..]),
        ("realistic plant, ideal sensors", &["sensor.ideal=true"][..]),
        ("nominal plant", &nominal[..]),
    ] {
        let mut raw_o = vec!["trajectory.smoothing_s=0"];
        raw_o.extend_from_slice(extra);
        let raw = run(&raw_o);
        let smooth = run(extra);
        for (name, f) in [("smoothing_s = 0    ", &raw), ("smoothing_s = 0.004", &smooth)] {
            println!(
                "point-to-point, CIRC, {label}, {name}: ME {:.4} mm, μ {:.5} mm, σ {:.5} mm, max |Δu| {:.3} mV, max |Δ²u| {:.3} mV",
                f.me_mm,
                f.mu_mm,
                f.sigma_mm,
                f.max_du_v * 1e3,
                f.max_d2u_v * 1e3
            );
        }
        assert!(smooth.max_du_v < raw.max_du_v, "{label}: input step {} V, raw {} V", smooth.max_du_v, raw.max_du_v);
        // On the realistic plant Δ²u is set by friction and sensor noise; on the nominal
        // plant by the setpoint, whose jerk step shows up in u as a step.
        if label == "nominal plant" {
            assert!(smooth.max_d2u_v < 0.6 * raw.max_d2u_v, "Δ²u {} V, raw {} V", smooth.max_d2u_v, raw.max_d2u_v);
        }
    }
}
