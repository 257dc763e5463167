//! Seeds in JSON, exact for every reader: **a u64 that BGE writes to JSON for others to
//! read, and that can exceed 2^53, is written as its decimal string** (`"12035550249420947055"`),
//! because a JSON reader that keeps numbers as f64 (JavaScript's `JSON.parse`, so Foxglove,
//! Lichtblick and any web viewer) rounds a larger integer to another value
//! (12035550249420947055 becomes 12035550249420947000, which draws another layout).
//!
//! The rule covers every seed in a JSON output: the episode seed and the config's `seed` in
//! `bge.Episode` (`/bge/episode` of a recording), and the run's seed, every episode's seed
//! and the config's `seed` in `bge eval --json` and `bge suite`'s `report.json` / `--json`.
//! Counts, indices, steps and times (`episode`, `steps`, `frames`, `start_time_ns`) stay
//! numbers: they cannot reach 2^53 in a run (2^53 ns of simulated time is 104 days).
//! Inputs written by people (levels, `levels/suite.json`) and the hand-offs between BGE's own
//! Rust and Python halves (the suite plan, a [`crate::sim::SimState`]'s bytes), which no JS
//! reader meets, keep plain numbers.
//!
//! Every reader takes both forms: the string, and the plain number the first recordings and
//! reports wrote (a u64 number parses exactly in serde_json). A string must be canonical
//! decimal ([`PATTERN`]), what the JSON schemas say of these fields.

use serde::Serializer;
use serde::de::{self, Deserializer, Visitor};
use std::fmt;

/// The JSON schema `pattern` of a u64 written as text: canonical decimal, no sign, no
/// leading zero.
pub const PATTERN: &str = "^(0|[1-9][0-9]*)$";

/// The schema description of such a field.
pub const DESCRIPTION: &str = "A u64 written as its decimal string, so that a JSON reader with f64 numbers (JSON.parse) keeps it exact; readers also accept a plain JSON integer, as earlier recordings wrote it.";

/// Parses `s` as [`PATTERN`] text.
pub fn parse(s: &str) -> Result<u64, String> {
    let canonical = !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) && (s == "0" || !s.starts_with('0'));
    if !canonical {
        return Err(format!("{s:?} is not a decimal u64 (digits only, no sign, no leading zero)"));
    }
    s.parse::<u64>().map_err(|_| format!("{s:?} is more than 2^64 - 1"))
}

/// Writes `v` as its decimal string (`#[serde(with = "crate::record::u64_text")]`).
pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

/// Reads a decimal string or a non-negative integer.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
    d.deserialize_any(U64Visitor)
}

struct U64Visitor;

impl Visitor<'_> for U64Visitor {
    type Value = u64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a u64 as a decimal string or an integer")
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<u64, E> {
        Ok(v)
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<u64, E> {
        u64::try_from(v).map_err(|_| E::custom(format!("{v} is negative, expected a u64")))
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<u64, E> {
        parse(v).map_err(E::custom)
    }
}

/// [`self`] for an `Option<u64>` (with `#[serde(default, skip_serializing_if = "Option::is_none")]`).
pub mod option {
    use super::*;

    /// Writes `Some(v)` as `v`'s decimal string, `None` as null.
    pub fn serialize<S: Serializer>(v: &Option<u64>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => s.collect_str(v),
            None => s.serialize_none(),
        }
    }

    /// Reads null, a decimal string or an integer.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<u64>, D::Error> {
        struct OptVisitor;
        impl<'de> Visitor<'de> for OptVisitor {
            type Value = Option<u64>;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("null, or a u64 as a decimal string or an integer")
            }
            fn visit_none<E: de::Error>(self) -> Result<Option<u64>, E> {
                Ok(None)
            }
            fn visit_unit<E: de::Error>(self) -> Result<Option<u64>, E> {
                Ok(None)
            }
            fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Option<u64>, D::Error> {
                super::deserialize(d).map(Some)
            }
        }
        d.deserialize_option(OptVisitor)
    }
}

/// The rule for an [`crate::config::EnvConfig`] in JSON: its `seed` as text, every other key
/// as the config's own serde form (`#[serde(with = "crate::record::u64_text::config")]`).
pub mod config {
    use crate::config::EnvConfig;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use serde_json::Value;

    /// Writes `c` with its `seed` as a decimal string.
    pub fn serialize<S: Serializer>(c: &EnvConfig, s: S) -> Result<S::Ok, S::Error> {
        let mut v = serde_json::to_value(c).map_err(serde::ser::Error::custom)?;
        if let Some(m) = v.as_object_mut() {
            m.insert("seed".into(), Value::String(c.seed.to_string()));
        }
        v.serialize(s)
    }

    /// Reads a config whose `seed` is a decimal string or an integer.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<EnvConfig, D::Error> {
        let mut v = Value::deserialize(d)?;
        if let Some(seed) = v.get_mut("seed")
            && let Some(text) = seed.as_str()
        {
            *seed = Value::from(super::parse(text).map_err(|e| serde::de::Error::custom(format!("seed: {e}")))?);
        }
        EnvConfig::deserialize(v).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
    struct T {
        #[serde(with = "super")]
        a: u64,
        #[serde(default, skip_serializing_if = "Option::is_none", with = "option")]
        b: Option<u64>,
    }

    #[test]
    fn text_out_both_forms_in_and_bad_text_named() {
        let big = 12035550249420947055u64;
        let s = serde_json::to_string(&T { a: big, b: Some(u64::MAX) }).unwrap();
        assert_eq!(s, r#"{"a":"12035550249420947055","b":"18446744073709551615"}"#);
        assert_eq!(serde_json::from_str::<T>(&s).unwrap(), T { a: big, b: Some(u64::MAX) });
        assert_eq!(serde_json::to_string(&T { a: 0, b: None }).unwrap(), r#"{"a":"0"}"#);
        // The first format's numbers.
        assert_eq!(serde_json::from_str::<T>(r#"{"a":12035550249420947055,"b":3}"#).unwrap(), T { a: big, b: Some(3) });
        assert_eq!(serde_json::from_str::<T>(r#"{"a":1,"b":null}"#).unwrap(), T { a: 1, b: None });
        for (bad, why) in [
            (r#"{"a":"-1"}"#, "not a decimal u64"),
            (r#"{"a":"+1"}"#, "not a decimal u64"),
            (r#"{"a":"01"}"#, "not a decimal u64"),
            (r#"{"a":""}"#, "not a decimal u64"),
            (r#"{"a":"1e3"}"#, "not a decimal u64"),
            (r#"{"a":"18446744073709551616"}"#, "more than 2^64 - 1"),
            (r#"{"a":-1}"#, "negative"),
            (r#"{"a":1.5}"#, "a u64 as a decimal string or an integer"),
        ] {
            let e = serde_json::from_str::<T>(bad).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
        // What PATTERN (the schema's) accepts, parse accepts.
        assert!(["0", "7", "10", "18446744073709551615"].iter().all(|s| parse(s).is_ok()));
        assert!(["00", "07", " 1", "1 ", "0x1"].iter().all(|s| parse(s).is_err()));
    }

    #[test]
    fn a_config_keeps_its_seed_exact_and_reads_the_number_form() {
        #[derive(serde::Serialize, serde::Deserialize)]
        struct W {
            #[serde(with = "config")]
            c: crate::config::EnvConfig,
        }
        let c = crate::config::EnvConfig { seed: u64::MAX - 2, ..Default::default() };
        let v = serde_json::to_value(W { c: c.clone() }).unwrap();
        assert_eq!(v["c"]["seed"], "18446744073709551613");
        assert_eq!(v["c"]["max_timesteps"], serde_json::to_value(&c).unwrap()["max_timesteps"]);
        assert_eq!(serde_json::from_value::<W>(v.clone()).unwrap().c, c);
        let mut old = v;
        old["c"]["seed"] = serde_json::Value::from(u64::MAX - 2);
        assert_eq!(serde_json::from_value::<W>(old.clone()).unwrap().c, c);
        old["c"]["seed"] = "x".into();
        assert!(serde_json::from_value::<W>(old).err().unwrap().to_string().contains("seed: \"x\" is not a decimal u64"));
    }
}
