//! `hil check-gains` and the check every run passes before it starts.
use hil_scenario::Scenario;
use hil_sim::linear::{check, GainCheck};

/// The check for a scenario.
pub fn check_scenario(s: &Scenario, delta: Option<[f64; 3]>) -> GainCheck {
    check(&hil_sim::linear::LoopSpec::from(s), delta)
}

/// One line for the start of a run.
pub fn one_line(c: &GainCheck) -> String {
    let scales = match (c.min_gain_scale, c.max_gain_scale) {
        (Some(lo), Some(hi)) => format!(", stable for gain scales {lo:.3} … {hi:.3}"),
        _ => String::new(),
    };
    let lambda = match c.lambda_eigenvalues {
        Some(e) => format!(", Λ eigenvalues {:.4} / {:.4} / {:.4}", e[0], e[1], e[2]),
        None => String::new(),
    };
    format!(
        "gain check ({}): sampled loop spectral radius {:.5} ({}){scales}{lambda}",
        c.controller,
        c.spectral_radius,
        if c.stable() { "stable" } else { "UNSTABLE" }
    )
}

/// Refuses a run whose gains are predicted unstable, unless forced.
pub fn preflight(s: &Scenario, force: bool) -> Result<GainCheck, String> {
    let c = check_scenario(s, None);
    if !c.stable() && !force {
        return Err(format!(
            "{}\nthe linearised sampled loop (controller.kind = {}, timing.io_delay_us = {}, timing.period_us = {}) is predicted unstable: \
             lower the gains, shorten timing.io_delay_us, or pass --force to run anyway",
            one_line(&c),
            s.controller.kind.key(),
            s.timing.io_delay_us,
            s.timing.period_us
        ));
    }
    Ok(c)
}

/// The full report of `hil check-gains`.
pub fn print_report(s: &Scenario, c: &GainCheck) {
    println!(
        "controller {} on scenario '{}' (T = {} µs, τ_io = {} µs)",
        c.controller, s.name, s.timing.period_us, s.timing.io_delay_us
    );
    match (c.lambda_eigenvalues, c.lambda_positive_definite) {
        (Some(e), Some(pd)) => println!(
            "  Theorem 1, Λ of eq. (29): eigenvalues {:.6}, {:.6}, {:.6} → {}",
            e[0],
            e[1],
            e[2],
            if pd { "positive definite" } else { "NOT positive definite" }
        ),
        _ => println!("  Theorem 1 does not apply to {}", c.controller),
    }
    match (c.beta, c.beta_required) {
        (Some(b), Some(r)) => println!(
            "  eq. (26): β = {b} {} δ1 + (δ3 + (k2 + k3)·δ2)/(k2·k3) = {r:.6}",
            if b >= r { "≥" } else { "< (violated)" }
        ),
        _ => println!("  eq. (26): give --delta D1,D2,D3 (bounds of Assumption 2) to check β"),
    }
    println!(
        "  sampled loop linearised at mid-stroke (ZOH, τ_io, velocity filter; β·sign(z2) left out): spectral radius {:.6} → {}",
        c.spectral_radius,
        if c.stable() { "stable" } else { "UNSTABLE" }
    );
    if let (Some(lo), Some(hi)) = (c.min_gain_scale, c.max_gain_scale) {
        println!("  all feedback gains × s stay stable for s in [{lo:.4}, {hi:.4}] (searched 0.001 … 100)");
    }
}
