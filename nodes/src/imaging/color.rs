//! A colour param: "#rrggbb", "#rgb", or [r, g, b] floats in 0..1.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(into = "String")]
pub struct Color(pub [f32; 3]);

impl From<Color> for String {
    fn from(c: Color) -> String {
        let b = c.0.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
        format!("#{:02x}{:02x}{:02x}", b[0], b[1], b[2])
    }
}

pub fn parse_hex(s: &str) -> Result<Color, String> {
    let hex = s.strip_prefix('#').ok_or_else(|| format!("colour \"{s}\" must start with '#'"))?;
    let digits: Vec<u32> = hex
        .chars()
        .map(|c| c.to_digit(16).ok_or_else(|| format!("colour \"{s}\": '{c}' is not a hex digit")))
        .collect::<Result<_, _>>()?;
    let rgb = match digits.len() {
        3 => [digits[0] * 17, digits[1] * 17, digits[2] * 17],
        6 => [digits[0] * 16 + digits[1], digits[2] * 16 + digits[3], digits[4] * 16 + digits[5]],
        n => return Err(format!("colour \"{s}\" has {n} hex digits; use #rgb or #rrggbb")),
    };
    Ok(Color(rgb.map(|v| v as f32 / 255.0)))
}

impl<'de> Deserialize<'de> for Color {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Hex(String),
            Rgb([f32; 3]),
        }
        match Repr::deserialize(d)
            .map_err(|_| serde::de::Error::custom("expected a colour: \"#rrggbb\", \"#rgb\" or [r, g, b] in 0..1"))?
        {
            Repr::Hex(s) => parse_hex(&s).map_err(serde::de::Error::custom),
            Repr::Rgb(v) => {
                if v.iter().all(|x| (0.0..=1.0).contains(x)) {
                    Ok(Color(v))
                } else {
                    Err(serde::de::Error::custom(format!("colour {v:?} has a component outside 0..1")))
                }
            }
        }
    }
}

impl schemars::JsonSchema for Color {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Color".into()
    }
    fn inline_schema() -> bool {
        true
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "\"#rrggbb\", \"#rgb\", or [r, g, b] in 0..1",
            "anyOf": [
                { "type": "string", "pattern": "^#([0-9a-fA-F]{3}|[0-9a-fA-F]{6})$" },
                { "type": "array", "items": { "type": "number", "minimum": 0, "maximum": 1 }, "minItems": 3, "maxItems": 3 }
            ]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_hex_forms_and_rejects_bad_ones() {
        assert_eq!(parse_hex("#ff0000").unwrap().0, [1.0, 0.0, 0.0]);
        assert_eq!(parse_hex("#0f0").unwrap().0, [0.0, 1.0, 0.0]);
        assert!(parse_hex("ff0000").is_err());
        assert!(parse_hex("#ff00").is_err());
        assert!(parse_hex("#gg0000").is_err());
        assert_eq!(String::from(Color([0.0, 0.5, 1.0])), "#0080ff");
    }
}
