//! The registry macro: from one line per gains block it declares the law modules and
//! generates [`ControllerKind`](crate::ControllerKind), [`ControllerParams`](crate::ControllerParams)
//! (one field per block), [`Controller`](crate::Controller) and every dispatch `match`.

/// `registry! { module::{Law, …}; … }`, see the crate docs.
macro_rules! registry {
    ($( $m:ident :: { $first:ident $(, $rest:ident)* $(,)? } );+ $(;)?) => {
        $(
            pub mod $m;
            pub use $m::{$first $(, $rest)*};
            // the laws of one line share its gains block
            $( const _: fn(<$rest as $crate::ControlLaw>::Gains) -> <$first as $crate::ControlLaw>::Gains = |g| g; )*
        )+
        $( $( const _: () = assert!(<$rest as $crate::ControlLaw>::STATES.len() <= $crate::MAX_LAW_STATES); )* )+
        $( const _: () = assert!(<$first as $crate::ControlLaw>::STATES.len() <= $crate::MAX_LAW_STATES); )+

        /// Which control law runs (`controller.kind`): one variant per registered law.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum ControllerKind {
            $(
                #[doc = concat!("[`", stringify!($first), "`]")]
                $first,
                $( #[doc = concat!("[`", stringify!($rest), "`]")] $rest, )*
            )+
        }

        impl ControllerKind {
            /// Every registered law, in registry order.
            pub const REGISTERED: &'static [ControllerKind] = &[$( ControllerKind::$first, $( ControllerKind::$rest, )* )+];

            /// Lower-case name, `controller.kind` in the TOML.
            pub const fn key(self) -> &'static str {
                match self {
                    $( ControllerKind::$first => <$first as $crate::ControlLaw>::KEY,
                       $( ControllerKind::$rest => <$rest as $crate::ControlLaw>::KEY, )* )+
                }
            }

            /// Name in tables and reports.
            pub const fn label(self) -> &'static str {
                match self {
                    $( ControllerKind::$first => <$first as $crate::ControlLaw>::LABEL,
                       $( ControllerKind::$rest => <$rest as $crate::ControlLaw>::LABEL, )* )+
                }
            }

            /// The control law in one line (for tables and reports).
            pub const fn law(self) -> &'static str {
                match self {
                    $( ControllerKind::$first => <$first as $crate::ControlLaw>::FORMULA,
                       $( ControllerKind::$rest => <$rest as $crate::ControlLaw>::FORMULA, )* )+
                }
            }

            /// The gains section the law reads, `[controller.<section>]`.
            pub const fn section(self) -> &'static str {
                match self {
                    $( ControllerKind::$first $( | ControllerKind::$rest )* => stringify!($m), )+
                }
            }

            /// The law of a `controller.kind` value.
            pub fn from_key(key: &str) -> Option<ControllerKind> {
                Self::REGISTERED.iter().copied().find(|k| k.key() == key)
            }

            /// The law of a label (`CIRC`, `RFC-I`).
            pub fn from_label(label: &str) -> Option<ControllerKind> {
                Self::REGISTERED.iter().copied().find(|k| k.label() == label)
            }

            /// "circ, flc, …": the allowed values, for error messages.
            pub fn keys() -> String {
                Self::REGISTERED.iter().map(|k| k.key()).collect::<Vec<_>>().join(", ")
            }
        }

        impl serde::Serialize for ControllerKind {
            fn serialize<Ser: serde::Serializer>(&self, s: Ser) -> Result<Ser::Ok, Ser::Error> {
                s.serialize_str(self.key())
            }
        }

        impl<'de> serde::Deserialize<'de> for ControllerKind {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let key = <std::borrow::Cow<'de, str>>::deserialize(d)?;
                ControllerKind::from_key(&key).ok_or_else(|| {
                    serde::de::Error::custom(format!(
                        "unknown controller '{key}': allowed {}",
                        ControllerKind::keys()
                    ))
                })
            }
        }

        /// `[controller]`: which law runs and every gains block, with units and defaults in
        /// one place.
        #[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct ControllerParams {
            /// The control law.
            pub kind: ControllerKind,
            $(
                #[doc = concat!("`[controller.", stringify!($m), "]`: gains of ", stringify!($first) $(, ", ", stringify!($rest))*, ".")]
                pub $m: <$first as $crate::ControlLaw>::Gains,
            )+
            /// Output saturation ±u_max.
            pub valve_limit_v: f64,
            /// Velocity measurement or estimation.
            pub velocity: $crate::VelocityParams,
        }

        impl Default for ControllerParams {
            fn default() -> Self {
                Self {
                    kind: ControllerKind::default(),
                    $( $m: Default::default(), )+
                    valve_limit_v: 10.0,
                    velocity: $crate::VelocityParams::default(),
                }
            }
        }

        impl ControllerParams {
            /// Every gains block's range checks, keys `<section>.<key>`.
            fn validate_gains(&self, errors: &mut Vec<hil_model::RangeError>) {
                $( $crate::section_errors(stringify!($m), &self.$m, errors); )+
            }

            /// The parameters with the selected law's feedback gains multiplied by `s`.
            pub fn scaled(&self, s: f64) -> Self {
                let mut q = *self;
                match self.kind {
                    $( ControllerKind::$first $( | ControllerKind::$rest )* => q.$m = $crate::GainsBlock::scaled(&self.$m, s), )+
                }
                q
            }

            /// The running law's gain `field` (a key of `[controller.<section>]`), if any.
            pub fn gain(&self, field: &str) -> Option<f64> {
                match self.kind {
                    $( ControllerKind::$first $( | ControllerKind::$rest )* => $crate::fields::get(&self.$m, field), )+
                }
            }

            /// The parameters with the running law's gain `field` set to `value`, without
            /// allocating; `None` if the law has no such gain.
            pub fn with_gain(&self, field: &str, value: f64) -> Option<Self> {
                let mut q = *self;
                match self.kind {
                    $( ControllerKind::$first $( | ControllerKind::$rest )* => q.$m = $crate::fields::set(&self.$m, field, value)?, )+
                }
                Some(q)
            }

            /// Each gain of the running law, in its block's order.
            pub fn each_gain(&self, f: impl FnMut(&'static str, f64)) {
                match self.kind {
                    $( ControllerKind::$first $( | ControllerKind::$rest )* => $crate::fields::each(&self.$m, f), )+
                }
            }

            /// Runs `v` with the selected law's type and gains.
            pub fn visit<V: $crate::LawVisitor>(&self, v: V) -> V::Output {
                match self.kind {
                    $( ControllerKind::$first => v.visit::<$first>(&self.$m),
                       $( ControllerKind::$rest => v.visit::<$rest>(&self.$m), )* )+
                }
            }
        }

        /// The law selected by the scenario, running: an enum, not a trait object, so the
        /// per-tick path has static dispatch and no allocation.
        #[derive(Debug, Clone, PartialEq)]
        pub enum Controller {
            $(
                #[doc = concat!("[`", stringify!($first), "`] running.")]
                $first($crate::Running<$first>),
                $( #[doc = concat!("[`", stringify!($rest), "`] running.")] $rest($crate::Running<$rest>), )*
            )+
        }

        impl Controller {
            /// The law the parameters select, with the nominal model `model` and sample
            /// period `period_s`.
            pub fn new(params: &ControllerParams, model: &hil_model::CylinderParams, period_s: f64) -> Self {
                let limit = params.valve_limit_v;
                match params.kind {
                    $(
                        ControllerKind::$first => Controller::$first($crate::Running::new(
                            <$first as $crate::ControlLaw>::new(&params.$m, model, period_s), limit)),
                        $( ControllerKind::$rest => Controller::$rest($crate::Running::new(
                            <$rest as $crate::ControlLaw>::new(&params.$m, model, period_s), limit)), )*
                    )+
                }
            }

            /// One control step.
            #[inline]
            pub fn update(&mut self, m: &$crate::Measurement, r: &$crate::Reference) -> $crate::Output {
                match self {
                    $( Controller::$first(c) => c.update(m, r), $( Controller::$rest(c) => c.update(m, r), )* )+
                }
            }

            /// The law's state.
            pub fn state(&self) -> $crate::LawMemory<f64> {
                match self {
                    $( Controller::$first(c) => c.state(), $( Controller::$rest(c) => c.state(), )* )+
                }
            }

            /// Sets the law's state (it counts as started).
            pub fn set_state(&mut self, state: $crate::LawMemory<f64>) {
                match self {
                    $( Controller::$first(c) => c.set_state(state), $( Controller::$rest(c) => c.set_state(state), )* )+
                }
            }
        }
    };
}
