//! `hil check-gains` and the check every run passes before it starts.
use hil_scenario::Scenario;
use hil_sim::linear::{check, GainCheck, LinearisationError, Mode};

/// The check for a scenario.
pub fn check_scenario(s: &Scenario, delta: Option<[f64; 3]>) -> Result<GainCheck, LinearisationError> {
    check(&hil_sim::linear::LoopSpec::from(s), delta)
}

/// "integral 87 %, x 13 %".
fn dominant(m: &Mode) -> String {
    let parts: Vec<String> =
        m.dominant_states.iter().map(|p| format!("{} {:.0} %", p.state.label(), 100.0 * p.share)).collect();
    parts.join(", ")
}

/// A number or "–" for a mode at z = 0.
fn or_dash(v: Option<f64>, f: impl Fn(f64) -> String) -> String {
    v.map_or_else(|| "–".into(), f)
}

/// One line for the start of a run.
pub fn one_line(c: &GainCheck) -> String {
    let scales = match (c.stable_scale_min, c.stable_scale_max) {
        (Some(lo), Some(hi)) => format!(", stable for gain scales {lo:.3} … {hi:.3}"),
        _ => String::new(),
    };
    let limit = match c.modes.first() {
        Some(m) => format!(
            ", largest |z| {:.6} ({} Hz, ζ {}: {})",
            m.magnitude,
            or_dash(m.frequency_hz, |f| format!("{f:.3}")),
            or_dash(m.damping_ratio, |z| format!("{z:.3}")),
            dominant(m)
        ),
        None => String::new(),
    };
    let lambda = match c.lambda_eigenvalues {
        Some(e) => format!(", Λ eigenvalues {:.4} / {:.4} / {:.4}", e[0], e[1], e[2]),
        None => String::new(),
    };
    format!(
        "gain check ({}): sampled loop spectral radius {:.6} ({}){limit}{scales}{lambda}",
        c.controller,
        c.spectral_radius,
        if c.stable { "stable" } else { "UNSTABLE" }
    )
}

/// A run refused by [`preflight`].
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    /// Its gains are predicted unstable.
    #[error(transparent)]
    Unstable(#[from] Unstable),
    /// The law cannot be linearised (it reads the mean pressure, or its declarations are wrong).
    #[error(transparent)]
    Linearisation(#[from] LinearisationError),
}

/// A run refused by [`preflight`]: its gains are predicted unstable.
#[derive(Debug, thiserror::Error)]
#[error(
    "{check}\nthe linearised sampled loop (controller.kind = {controller}, timing.io_delay_us = {io_delay_us}, timing.period_us = {period_us}) is predicted unstable: \
     lower the gains, shorten timing.io_delay_us, or pass --force to run anyway"
)]
pub struct Unstable {
    /// The gain check in one line.
    pub check: String,
    /// `controller.kind`.
    pub controller: &'static str,
    /// `timing.io_delay_us`.
    pub io_delay_us: u32,
    /// `timing.period_us`.
    pub period_us: u32,
}

/// Refuses a run whose gains are predicted unstable, or whose law the check cannot
/// linearise, unless forced; the line to print at the start of the run.
pub fn preflight(s: &Scenario, force: bool) -> Result<String, Refused> {
    let c = match check_scenario(s, None) {
        Ok(c) => c,
        Err(e) if force => return Ok(format!("gain check skipped (--force): {e}")),
        Err(e) => return Err(e.into()),
    };
    if !c.stable && !force {
        return Err(Refused::Unstable(Unstable {
            check: one_line(&c),
            controller: s.controller.kind.key(),
            io_delay_us: s.timing.io_delay_us,
            period_us: s.timing.period_us,
        }));
    }
    Ok(one_line(&c))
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
    let states: Vec<&str> = c.states.iter().map(|s| s.label()).collect();
    println!(
        "  sampled loop linearised at mid-stroke (exact Jacobian of one tick: ZOH, τ_io, RK4, and the law's own step differentiated; β·sign(z2) left out),\n  \
         states [{}]: spectral radius {:.6} → {}",
        states.join(", "),
        c.spectral_radius,
        if c.stable { "stable" } else { "UNSTABLE" }
    );
    if let (Some(lo), Some(hi)) = (c.stable_scale_min, c.stable_scale_max) {
        println!("  all feedback gains × s stay stable for s in [{lo:.4}, {hi:.4}] (searched 0.001 … 100)");
    }
    println!("  modes, largest |z| first (s = ln z / T, f = |s|/2π, ζ = −Re s / |s|):");
    println!("  {:>10} {:>24} {:>10} {:>7}   dominant states", "|z|", "s (1/s)", "f (Hz)", "ζ");
    for m in &c.modes {
        let s = match (m.s_re_per_s, m.s_im_rad_per_s) {
            (Some(re), Some(im)) if m.z_im != 0.0 => format!("{re:.2} ± {im:.2}i"),
            (Some(re), Some(im)) if im != 0.0 => format!("{re:.2} + {im:.2}i"),
            (Some(re), _) => format!("{re:.2}"),
            _ => "−∞ (z = 0)".into(),
        };
        println!(
            "  {:>10.6} {:>24} {:>10} {:>7}   {}",
            m.magnitude,
            s,
            or_dash(m.frequency_hz, |f| format!("{f:.3}")),
            or_dash(m.damping_ratio, |z| format!("{z:.3}")),
            dominant(m)
        );
    }
}
