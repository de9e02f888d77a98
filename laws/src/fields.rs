//! A gains block's `f64` fields by name, read and replaced without allocating: a run-time
//! parameter change (`hil tune`) is decoded by the controller process between ticks, and the
//! loop's allocation count must not move with it. Both directions go through the block's own
//! serde derive (so the names are the scenario's keys and nothing is listed twice): reading
//! serialises the block into a lister that hands over each field; replacing deserialises the block
//! from a map that serves the derive's own field list, each value the old one but the named.
use core::fmt::Display;

use serde::de::value::{BorrowedStrDeserializer, Error as DeError, F64Deserializer};
use serde::de::{self, DeserializeSeed, IntoDeserializer, MapAccess, Visitor};
use serde::ser::{self, Impossible, Serialize, SerializeStruct};

use crate::GainsBlock;

/// The value of the `f64` field `name` of `block`; `None` if it has none of that name.
pub fn get<G: Serialize>(block: &G, name: &str) -> Option<f64> {
    let mut found = None;
    each(block, |key, v| {
        if key == name {
            found = Some(v);
        }
    });
    found
}

/// `block` with its `f64` field `name` set to `value`; `None` if it has none of that name.
pub fn set<G: GainsBlock>(block: &G, name: &str, value: f64) -> Option<G> {
    get(block, name)?;
    G::deserialize(Replaced { from: block, name, value }).ok()
}

/// Each `f64` field of `block`, in declaration order (for an error listing the keys).
pub fn each<G: Serialize>(block: &G, mut f: impl FnMut(&'static str, f64)) {
    let _ = block.serialize(Lister(&mut f));
}

/// The serialiser's error: nothing to say (the callers answer `None`), and no allocation.
#[derive(Debug)]
struct Fail;

impl Display for Fail {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("not a block of f64 fields")
    }
}

impl std::error::Error for Fail {}

impl ser::Error for Fail {
    fn custom<T: Display>(_: T) -> Self {
        Fail
    }
}

/// The serialiser methods a block of `f64` fields never calls.
macro_rules! refuse {
    ($($f:ident($($t:ty),*)),* $(,)?) => {
        $( fn $f(self, $(_: $t),*) -> Result<Self::Ok, Fail> { Err(Fail) } )*
    };
}

/// The methods of [`ser::Serializer`] other than `serialize_struct` and `serialize_f64`.
macro_rules! refuse_all_but_struct {
    () => {
        type SerializeSeq = Impossible<(), Fail>;
        type SerializeTuple = Impossible<(), Fail>;
        type SerializeTupleStruct = Impossible<(), Fail>;
        type SerializeTupleVariant = Impossible<(), Fail>;
        type SerializeMap = Impossible<(), Fail>;
        type SerializeStructVariant = Impossible<(), Fail>;
        refuse!(
            serialize_bool(bool),
            serialize_i8(i8),
            serialize_i16(i16),
            serialize_i32(i32),
            serialize_i64(i64),
            serialize_u8(u8),
            serialize_u16(u16),
            serialize_u32(u32),
            serialize_u64(u64),
            serialize_f32(f32),
            serialize_char(char),
            serialize_str(&str),
            serialize_bytes(&[u8]),
            serialize_none(),
            serialize_unit(),
            serialize_unit_struct(&'static str),
            serialize_unit_variant(&'static str, u32, &'static str),
        );
        fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), Fail> {
            Err(Fail)
        }
        fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, _: &T) -> Result<(), Fail> {
            Err(Fail)
        }
        fn serialize_newtype_variant<T: ?Sized + Serialize>(
            self,
            _: &'static str,
            _: u32,
            _: &'static str,
            _: &T,
        ) -> Result<(), Fail> {
            Err(Fail)
        }
        fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, Fail> {
            Err(Fail)
        }
        fn serialize_tuple(self, _: usize) -> Result<Self::SerializeTuple, Fail> {
            Err(Fail)
        }
        fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, Fail> {
            Err(Fail)
        }
        fn serialize_tuple_variant(
            self,
            _: &'static str,
            _: u32,
            _: &'static str,
            _: usize,
        ) -> Result<Self::SerializeTupleVariant, Fail> {
            Err(Fail)
        }
        fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Fail> {
            Err(Fail)
        }
        fn serialize_struct_variant(
            self,
            _: &'static str,
            _: u32,
            _: &'static str,
            _: usize,
        ) -> Result<Self::SerializeStructVariant, Fail> {
            Err(Fail)
        }
    };
}

/// Takes the one `f64` a field serialises to.
struct Grab<'a>(&'a mut Option<f64>);

impl ser::Serializer for Grab<'_> {
    type Ok = ();
    type Error = Fail;
    type SerializeStruct = Impossible<(), Fail>;
    refuse_all_but_struct!();
    fn serialize_f64(self, v: f64) -> Result<(), Fail> {
        *self.0 = Some(v);
        Ok(())
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeStruct, Fail> {
        Err(Fail)
    }
}

/// Walks a block's fields and hands each `f64` one to a callback.
struct Lister<'f, F: FnMut(&'static str, f64)>(&'f mut F);

impl<'f, F: FnMut(&'static str, f64)> ser::Serializer for Lister<'f, F> {
    type Ok = ();
    type Error = Fail;
    type SerializeStruct = Self;
    refuse_all_but_struct!();
    fn serialize_f64(self, _: f64) -> Result<(), Fail> {
        Err(Fail)
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self, Fail> {
        Ok(self)
    }
}

impl<F: FnMut(&'static str, f64)> SerializeStruct for Lister<'_, F> {
    type Ok = ();
    type Error = Fail;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, value: &T) -> Result<(), Fail> {
        let mut v = None;
        let _ = value.serialize(Grab(&mut v));
        if let Some(v) = v {
            (self.0)(key, v);
        }
        Ok(())
    }
    fn end(self) -> Result<(), Fail> {
        Ok(())
    }
}

/// A block served back to its own `Deserialize`, field `name` replaced by `value`.
struct Replaced<'a, 'n, G> {
    from: &'a G,
    name: &'n str,
    value: f64,
}

impl<'de, G: Serialize> de::Deserializer<'de> for Replaced<'_, '_, G> {
    type Error = DeError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, DeError> {
        Err(de::Error::custom("a gains block is a struct"))
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DeError> {
        visitor.visit_map(Fields { block: self, fields, at: 0 })
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option unit
        unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
    }
}

/// The derive's own field list, one key and value at a time.
struct Fields<'a, 'n, G> {
    block: Replaced<'a, 'n, G>,
    fields: &'static [&'static str],
    at: usize,
}

impl<'de, G: Serialize> MapAccess<'de> for Fields<'_, '_, G> {
    type Error = DeError;

    fn next_key_seed<K: DeserializeSeed<'de>>(&mut self, seed: K) -> Result<Option<K::Value>, DeError> {
        match self.fields.get(self.at) {
            Some(&key) => seed.deserialize(BorrowedStrDeserializer::new(key)).map(Some),
            None => Ok(None),
        }
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, DeError> {
        let key = self.fields[self.at];
        self.at += 1;
        let b = &self.block;
        let v = if key == b.name {
            b.value
        } else {
            get(b.from, key).ok_or_else(|| de::Error::custom("a gains block has f64 fields only"))?
        };
        let d: F64Deserializer<DeError> = v.into_deserializer();
        seed.deserialize(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::circ::CircGains;
    use crate::pi::PiGains;

    #[test]
    fn fields_are_read_and_replaced_by_their_scenario_names() {
        let g = CircGains::default();
        assert_eq!(get(&g, "k2"), Some(600.0));
        assert_eq!(get(&g, "nope"), None);
        let h = set(&g, "kr", 0.1 + 0.2).unwrap();
        assert_eq!(h, CircGains { kr: 0.1 + 0.2, ..g });
        assert_eq!(set(&g, "k9", 1.0), None);
        let p = set(&PiGains::default(), "ki_v_per_m_s", 7.0).unwrap();
        assert_eq!(p, PiGains { ki_v_per_m_s: 7.0, ..PiGains::default() });
        let mut names = Vec::new();
        each(&g, |k, v| names.push((k, v)));
        assert_eq!(names, [("k1", 1800.0), ("k2", 600.0), ("k3", 100.0), ("kr", 1000.0), ("beta", 80000.0)]);
    }
}
