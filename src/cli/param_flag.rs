//! Clap value parsers for flags that set a node param: the range is read from
//! the param's schema (the kind's `#[schemars(range)]` attribute), so a flag and
//! the graph param cannot disagree, and a bad value is a usage error (exit 2)
//! naming the flag.

use std::marker::PhantomData;
use std::str::FromStr;

use clap::builder::TypedValueParser;
use clap::error::ErrorKind;

use crate::graph::schema::{self, Range};

/// Parses a `T` and checks it against the schema range of `field` of the params type `P`.
pub struct ParamFlag<T> {
    range: Range,
    _t: PhantomData<fn() -> T>,
}

impl<T> Clone for ParamFlag<T> {
    fn clone(&self) -> Self {
        ParamFlag { range: self.range, _t: PhantomData }
    }
}

impl<T> ParamFlag<T> {
    /// Panics when `P` has no ranged field `field`: a programming error, caught by the CLI tests.
    pub fn of<P: schemars::JsonSchema>(field: &str) -> Self {
        let info = schema::analyse(&schemars::schema_for!(P));
        let range = info
            .ranges
            .iter()
            .find(|(f, _)| f == field)
            .map(|(_, r)| *r)
            .unwrap_or_else(|| panic!("{} has no ranged param `{field}`", std::any::type_name::<P>()));
        ParamFlag { range, _t: PhantomData }
    }
}

impl<T> TypedValueParser for ParamFlag<T>
where
    T: FromStr + Numeric + Copy + Send + Sync + 'static,
    T::Err: std::fmt::Display,
{
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<T, clap::Error> {
        let flag = arg.map_or_else(|| "value".to_string(), |a| a.to_string());
        let text = value.to_string_lossy();
        let fail = |why: String| {
            clap::Error::raw(ErrorKind::ValueValidation, format!("invalid value '{text}' for '{flag}': {why}\n"))
                .with_cmd(cmd)
        };
        let v: T = text.parse().map_err(|e: T::Err| fail(e.to_string()))?;
        match self.range.violation(v.to_f64()) {
            Some(why) => Err(fail(why)),
            None => Ok(v),
        }
    }
}

/// Numbers a flag can hold, as the schema compares them.
pub trait Numeric {
    fn to_f64(self) -> f64;
}

macro_rules! numeric {
    ($($t:ty),*) => {$(
        impl Numeric for $t {
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    )*};
}
numeric!(u32, u64, usize, f32, f64);
