//! The registry and every registered law's declarations, checked by differentiating the
//! law's own step (dual numbers): a law that says it does not read an input must not depend
//! on it, and a law touches no state entry it does not declare.
use hil_model::num_dual::Dual64;
use proptest::prelude::*;

use super::*;

const T: f64 = 500e-6;

/// d u/d input and the state written past the declared entries, at one point.
struct Sensitivity {
    du_dv: f64,
    du_dp1: f64,
    du_dp2: f64,
    state_past_declared: [f64; MAX_LAW_STATES],
}

struct Probe {
    m: Measurement,
    r: Reference,
    first: bool,
}

impl LawVisitor for &Probe {
    type Output = (Sensitivity, usize, bool, bool);
    fn visit<L: ControlLaw>(self, gains: &L::Gains) -> Self::Output {
        let law = L::new(gains, &CylinderParams::default(), T);
        let seed = |which: usize| {
            let d = |i: usize, x: f64| if i == which { Dual64::from(x).derivative() } else { Dual64::from(x) };
            let m = Measurement {
                position_m: Dual64::from(self.m.position_m),
                velocity_m_per_s: d(0, self.m.velocity_m_per_s),
                p1_pa: d(1, self.m.p1_pa),
                p2_pa: d(2, self.m.p2_pa),
            };
            let r = Reference {
                position_m: Dual64::from(self.r.position_m),
                velocity_m_per_s: Dual64::from(self.r.velocity_m_per_s),
                acceleration_m_per_s2: Dual64::from(self.r.acceleration_m_per_s2),
                jerk_m_per_s3: Dual64::from(self.r.jerk_m_per_s3),
            };
            // a sentinel in every entry, to see which the step writes
            let mut state = [Dual64::from(0.125); MAX_LAW_STATES];
            let u = law.step(&mut state, &m, &r, self.first);
            (u.eps, state.map(|s| s.re))
        };
        let (du_dv, state) = seed(0);
        let (du_dp1, _) = seed(1);
        let (du_dp2, _) = seed(2);
        let mut past = [0.125; MAX_LAW_STATES];
        past[L::STATES.len()..].copy_from_slice(&state[L::STATES.len()..]);
        (
            Sensitivity { du_dv, du_dp1, du_dp2, state_past_declared: past },
            L::STATES.len(),
            L::READS_VELOCITY,
            L::READS_PRESSURES,
        )
    }
}

proptest! {
    #[test]
    fn every_law_reads_only_what_it_declares_and_keeps_to_its_states(
        x in -0.02f64..0.02, v in -0.2f64..0.2, p1 in 1e6f64..9e6, p2 in 1e6f64..9e6,
        xd in -0.02f64..0.02, vd in -0.2f64..0.2, ad in -2.0f64..2.0, first: bool,
    ) {
        let probe = Probe {
            m: Measurement { position_m: x, velocity_m_per_s: v, p1_pa: p1, p2_pa: p2 },
            r: Reference { position_m: xd, velocity_m_per_s: vd, acceleration_m_per_s2: ad, jerk_m_per_s3: 0.0 },
            first,
        };
        for &kind in ControllerKind::REGISTERED {
            let p = ControllerParams { kind, ..Default::default() };
            let (s, n, reads_v, reads_p) = p.visit(&probe);
            if !reads_v {
                prop_assert_eq!(s.du_dv, 0.0, "{} says it does not read the velocity", kind.key());
            }
            if !reads_p {
                prop_assert_eq!((s.du_dp1, s.du_dp2), (0.0, 0.0), "{} says it does not read the pressures", kind.key());
            }
            prop_assert!(s.state_past_declared.iter().all(|&e| e == 0.125), "{} writes past its {n} states", kind.key());
        }
    }
}

/// The declarations are not vacuous: the built-in laws that say they read an input do
/// depend on it (at one of a few points).
#[test]
fn the_built_in_laws_that_read_velocity_and_pressures_depend_on_them() {
    use ControllerKind::*;
    let points = [(0.001, 0.01, 5.3e6, 4.8e6), (-0.004, -0.03, 4.1e6, 6.2e6)];
    for kind in [Circ, Flc, Rfc, RfcIntegral, Pi, Vfpi, PdFf] {
        let (mut dv, mut dp) = (false, false);
        for (x, v, p1, p2) in points {
            let probe = Probe {
                m: Measurement { position_m: x, velocity_m_per_s: v, p1_pa: p1, p2_pa: p2 },
                r: Reference { position_m: 0.0012, velocity_m_per_s: 0.02, ..Default::default() },
                first: false,
            };
            let (s, _, reads_v, reads_p) = ControllerParams { kind, ..Default::default() }.visit(&probe);
            dv |= s.du_dv != 0.0;
            dp |= s.du_dp1 != 0.0 || s.du_dp2 != 0.0;
            assert!(reads_v || s.du_dv == 0.0, "{}", kind.key());
            assert!(reads_p || (s.du_dp1, s.du_dp2) == (0.0, 0.0), "{}", kind.key());
        }
        let (_, _, reads_v, reads_p) = ControllerParams { kind, ..Default::default() }.visit(&Probe {
            m: Measurement { position_m: 0.0, velocity_m_per_s: 0.0, p1_pa: 5e6, p2_pa: 5e6 },
            r: Reference::default(),
            first: false,
        });
        assert_eq!((dv, dp), (reads_v, reads_p), "{}", kind.key());
    }
}

#[test]
fn the_registry_names_each_law_once_and_round_trips_through_toml() {
    let keys: std::collections::BTreeSet<_> = ControllerKind::REGISTERED.iter().map(|k| k.key()).collect();
    let labels: std::collections::BTreeSet<_> = ControllerKind::REGISTERED.iter().map(|k| k.label()).collect();
    assert_eq!(keys.len(), ControllerKind::REGISTERED.len());
    assert_eq!(labels.len(), ControllerKind::REGISTERED.len());
    for &kind in ControllerKind::REGISTERED {
        assert_eq!(ControllerKind::from_key(kind.key()), Some(kind));
        assert_eq!(ControllerKind::from_label(kind.label()), Some(kind));
        let p = ControllerParams { kind, ..Default::default() };
        let text = toml::to_string(&p).unwrap();
        assert_eq!(toml::from_str::<ControllerParams>(&text).unwrap(), p, "{text}");
    }
    assert_eq!(ControllerKind::PAPER.map(|k| k.label()), ["RFC", "PI", "FLC", "VFPI", "CIRC"]);
    let e = toml::from_str::<ControllerParams>("kind = \"mine\"").unwrap_err().to_string();
    assert!(e.contains("unknown controller 'mine'") && e.contains(&ControllerKind::keys()), "{e}");
    // laws of one registry line share its block; each line is one section
    assert_eq!(ControllerKind::Flc.section(), "circ");
    assert_eq!(ControllerKind::Vfpi.section(), "pi");
    assert_eq!(ControllerKind::PdFf.section(), "pdff");
}

#[test]
fn every_gains_block_is_validated_under_its_section() {
    let mut p = ControllerParams::default();
    p.circ.k1 = -1.0;
    p.pi.kp_v_per_m = f64::NAN;
    p.pdff.kd_v_s_per_m = -3.0;
    let mut e = Vec::new();
    p.validate(T, &mut e);
    let keys: Vec<&str> = e.iter().map(|e| e.key.as_str()).collect();
    assert_eq!(keys, ["circ.k1", "pi.kp_v_per_m", "pdff.kd_v_s_per_m"], "{e:?}");
}

#[test]
fn scaling_touches_only_the_selected_laws_feedback_gains() {
    let p = ControllerParams { kind: ControllerKind::Vfpi, ..Default::default() };
    let q = p.scaled(2.0);
    assert_eq!(q.pi.kp_v_per_m, 2.0 * p.pi.kp_v_per_m);
    assert_eq!(q.pi.ki_v_per_m_s, 2.0 * p.pi.ki_v_per_m_s);
    assert_eq!(q.pi.kf_v_s_per_m, p.pi.kf_v_s_per_m);
    assert_eq!((q.circ, q.pdff), (p.circ, p.pdff));
}

#[test]
fn the_f64_step_and_the_dual_step_agree_on_the_value() {
    // the gain check differentiates the same arithmetic the run performs, over three ticks
    let m = Measurement { position_m: 0.003, velocity_m_per_s: -0.02, p1_pa: 4.7e6, p2_pa: 5.6e6 };
    let r = Reference { position_m: 0.0025, velocity_m_per_s: -0.01, acceleration_m_per_s2: 0.4, jerk_m_per_s3: 3.0 };
    for &kind in ControllerKind::REGISTERED {
        struct Both(Measurement, Reference);
        impl LawVisitor for &Both {
            type Output = (f64, f64);
            fn visit<L: ControlLaw>(self, gains: &L::Gains) -> (f64, f64) {
                let law = L::new(gains, &CylinderParams::default(), T);
                let d = |x: f64| Dual64::from(x);
                let md = Measurement {
                    position_m: d(self.0.position_m),
                    velocity_m_per_s: d(self.0.velocity_m_per_s),
                    p1_pa: d(self.0.p1_pa),
                    p2_pa: d(self.0.p2_pa),
                };
                let rd = Reference {
                    position_m: d(self.1.position_m),
                    velocity_m_per_s: d(self.1.velocity_m_per_s),
                    acceleration_m_per_s2: d(self.1.acceleration_m_per_s2),
                    jerk_m_per_s3: d(self.1.jerk_m_per_s3),
                };
                let (mut s1, mut s2) = ([0.0; MAX_LAW_STATES], [d(0.0); MAX_LAW_STATES]);
                let mut a = (0.0, 0.0);
                for first in [true, false, false] {
                    a = (law.step(&mut s1, &self.0, &self.1, first), law.step(&mut s2, &md, &rd, first).re);
                }
                a
            }
        }
        let (a, b) = ControllerParams { kind, ..Default::default() }.visit(&Both(m, r));
        // equal up to rounding: the dual type divides by multiplying with the reciprocal
        assert!((a - b).abs() <= 1e-14 * a.abs().max(1e-300), "{}: {a} vs {b}", kind.key());
    }
}
