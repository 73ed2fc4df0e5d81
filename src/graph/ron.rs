//! A hand-written RON parser producing [`Value`] trees with byte spans.
//!
//! The `ron` crate exposes no spans for values, and it folds repeated map keys,
//! so diagnostics could neither point at a value nor report duplicate node ids.
//!
//! Accepted: `//` and nested `/* */` comments; strings with escapes (`\n \t \r
//! \0 \\ \" \' \u{..} \uXXXX`), raw strings `r"..."` / `r#"..."#`, chars `'c'`;
//! integers and floats (sign, `_` separators, fraction, exponent, `0x`/`0b`/`0o`);
//! `true` / `false`; `None` (unit) and `Some(x)` (x); `()` unit; `(a: 1)` structs,
//! `(1, 2)` tuples, optionally named (`Name(..)`, the name is ignored); `[..]`
//! lists; `{ k: v }` maps; trailing commas; any other bare identifier is a
//! string (so enum variants may be written `lanczos3` or `"lanczos3"`).

use iceg_nodes::value::{Span, Value, ValueKind};

/// Deeper nesting is an error rather than a stack overflow.
pub const MAX_DEPTH: usize = 128;

#[derive(Debug, Clone, PartialEq)]
pub struct SyntaxError {
    pub span: Span,
    pub message: String,
}

pub fn parse(text: &str) -> Result<Value, SyntaxError> {
    // A UTF-8 byte order mark (some Windows editors write one) is not content.
    let start = if text.starts_with('\u{feff}') { '\u{feff}'.len_utf8() } else { 0 };
    let mut p = Parser { src: text, bytes: text.as_bytes(), pos: start, depth: 0 };
    p.skip_trivia()?;
    let value = p.value()?;
    p.skip_trivia()?;
    if p.pos < p.bytes.len() {
        return Err(p.error_here("unexpected text after the end of the value"));
    }
    Ok(value)
}

struct Parser<'a> {
    src: &'a str,
    bytes: &'a [u8],
    pos: usize,
    depth: usize,
}

fn is_ident_start(b: u8) -> bool {
    b.is_ascii_alphabetic() || b == b'_'
}
fn is_ident_char(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

impl<'a> Parser<'a> {
    fn peek(&self) -> Option<u8> {
        self.bytes.get(self.pos).copied()
    }

    fn error(&self, start: usize, end: usize, message: impl Into<String>) -> SyntaxError {
        SyntaxError { span: Span::new(start, end.max(start)), message: message.into() }
    }

    /// Error at the current character (or at the end of the file).
    fn error_here(&self, message: &str) -> SyntaxError {
        match self.src[self.pos..].chars().next() {
            Some(c) => {
                self.error(self.pos, self.pos + c.len_utf8(), format!("{message}: found `{}`", c.escape_debug()))
            }
            None => self.error(self.pos, self.pos, format!("{message}: found the end of the file")),
        }
    }

    fn skip_trivia(&mut self) -> Result<(), SyntaxError> {
        loop {
            match self.peek() {
                Some(b' ' | b'\t' | b'\n' | b'\r') => self.pos += 1,
                Some(b'/') if self.bytes.get(self.pos + 1) == Some(&b'/') => {
                    while let Some(b) = self.peek() {
                        if b == b'\n' {
                            break;
                        }
                        self.pos += 1;
                    }
                }
                Some(b'/') if self.bytes.get(self.pos + 1) == Some(&b'*') => self.block_comment()?,
                _ => return Ok(()),
            }
        }
    }

    fn block_comment(&mut self) -> Result<(), SyntaxError> {
        let start = self.pos;
        self.pos += 2;
        let mut nesting = 1usize;
        while nesting > 0 {
            match (self.peek(), self.bytes.get(self.pos + 1)) {
                (None, _) => {
                    return Err(self.error(start, start + 2, "comment `/*` is never closed"));
                }
                (Some(b'*'), Some(b'/')) => {
                    nesting -= 1;
                    self.pos += 2;
                }
                (Some(b'/'), Some(b'*')) => {
                    nesting += 1;
                    self.pos += 2;
                }
                _ => self.pos += 1,
            }
        }
        Ok(())
    }

    fn value(&mut self) -> Result<Value, SyntaxError> {
        if self.depth >= MAX_DEPTH {
            return Err(self.error(
                self.pos,
                self.pos + 1,
                format!("values are nested more than {MAX_DEPTH} levels deep"),
            ));
        }
        self.depth += 1;
        let result = self.value_inner();
        self.depth -= 1;
        result
    }

    fn value_inner(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        match self.peek() {
            Some(b'"') => self.string(),
            Some(b'\'') => self.char_literal(),
            Some(b'r') if matches!(self.bytes.get(self.pos + 1), Some(b'"' | b'#')) => self.raw_string(),
            Some(b'0'..=b'9' | b'-' | b'+' | b'.') => self.number(),
            Some(b'[') => {
                self.pos += 1;
                let items = self.items(b']')?;
                Ok(Value::new(ValueKind::List(items), Span::new(start, self.pos)))
            }
            Some(b'{') => self.map(),
            Some(b'(') => self.parens(start),
            Some(b) if is_ident_start(b) => self.identifier_value(),
            _ => Err(self.error_here("expected a value")),
        }
    }

    fn identifier(&mut self) -> &'a str {
        let start = self.pos;
        while self.peek().is_some_and(is_ident_char) {
            self.pos += 1;
        }
        &self.src[start..self.pos]
    }

    fn identifier_value(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        let ident = self.identifier();
        let span = Span::new(start, self.pos);
        let after_ident = self.pos;
        self.skip_trivia()?;
        let followed_by_paren = self.peek() == Some(b'(');
        match ident {
            "true" => Ok(Value::new(ValueKind::Bool(true), span)),
            "false" => Ok(Value::new(ValueKind::Bool(false), span)),
            "None" => Ok(Value::new(ValueKind::Unit, span)),
            "Some" if followed_by_paren => {
                self.pos += 1;
                self.skip_trivia()?;
                let inner = self.value()?;
                self.skip_trivia()?;
                if self.peek() == Some(b',') {
                    self.pos += 1;
                    self.skip_trivia()?;
                }
                self.expect(b')', "expected `)` to close `Some(`")?;
                Ok(inner)
            }
            // A named struct or tuple: the name carries no meaning here.
            _ if followed_by_paren => {
                let paren = self.pos;
                let mut v = self.parens(paren)?;
                v.span.start = start;
                Ok(v)
            }
            _ => {
                self.pos = after_ident;
                Ok(Value::new(ValueKind::Str(ident.to_string()), span))
            }
        }
    }

    fn expect(&mut self, byte: u8, message: &str) -> Result<(), SyntaxError> {
        if self.peek() == Some(byte) {
            self.pos += 1;
            Ok(())
        } else {
            Err(self.error_here(message))
        }
    }

    /// Comma-separated values up to `close` (the opener already consumed).
    fn items(&mut self, close: u8) -> Result<Vec<Value>, SyntaxError> {
        let mut items = Vec::new();
        loop {
            self.skip_trivia()?;
            if self.peek() == Some(close) {
                self.pos += 1;
                return Ok(items);
            }
            items.push(self.value()?);
            self.skip_trivia()?;
            match self.peek() {
                Some(b',') => self.pos += 1,
                Some(b) if b == close => {}
                _ => return Err(self.error_here(&format!("expected `,` or `{}`", close as char))),
            }
        }
    }

    fn map(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        self.pos += 1;
        let mut entries = Vec::new();
        loop {
            self.skip_trivia()?;
            if self.peek() == Some(b'}') {
                self.pos += 1;
                return Ok(Value::new(ValueKind::Map(entries), Span::new(start, self.pos)));
            }
            let key = self.value()?;
            self.skip_trivia()?;
            self.expect(b':', "expected `:` after the map key")?;
            self.skip_trivia()?;
            let value = self.value()?;
            entries.push((key, value));
            self.skip_trivia()?;
            match self.peek() {
                Some(b',') => self.pos += 1,
                Some(b'}') => {}
                _ => return Err(self.error_here("expected `,` or `}`")),
            }
        }
    }

    /// `()`, `(field: v, ..)` or `(a, b, ..)`, the `(` at `self.pos`.
    fn parens(&mut self, start: usize) -> Result<Value, SyntaxError> {
        self.pos += 1;
        self.skip_trivia()?;
        if self.peek() == Some(b')') {
            self.pos += 1;
            return Ok(Value::new(ValueKind::Unit, Span::new(start, self.pos)));
        }
        if self.starts_field() {
            return self.struct_fields(start);
        }
        let items = self.items(b')')?;
        Ok(Value::new(ValueKind::List(items), Span::new(start, self.pos)))
    }

    /// Is the text at `pos` an identifier followed by `:`?
    fn starts_field(&mut self) -> bool {
        let saved = self.pos;
        let is_field = self.peek().is_some_and(is_ident_start) && {
            self.identifier();
            self.skip_trivia().is_ok() && self.peek() == Some(b':')
        };
        self.pos = saved;
        is_field
    }

    fn struct_fields(&mut self, start: usize) -> Result<Value, SyntaxError> {
        let mut entries = Vec::new();
        loop {
            self.skip_trivia()?;
            if self.peek() == Some(b')') {
                self.pos += 1;
                return Ok(Value::new(ValueKind::Map(entries), Span::new(start, self.pos)));
            }
            if !self.peek().is_some_and(is_ident_start) {
                return Err(self.error_here("expected a field name"));
            }
            let key_start = self.pos;
            let name = self.identifier();
            let key = Value::new(ValueKind::Str(name.to_string()), Span::new(key_start, self.pos));
            self.skip_trivia()?;
            self.expect(b':', "expected `:` after the field name")?;
            self.skip_trivia()?;
            let value = self.value()?;
            entries.push((key, value));
            self.skip_trivia()?;
            match self.peek() {
                Some(b',') => self.pos += 1,
                Some(b')') => {}
                _ => return Err(self.error_here("expected `,` or `)`")),
            }
        }
    }

    fn string(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        self.pos += 1;
        let mut out = String::new();
        loop {
            let rest = &self.src[self.pos..];
            // Copy the run up to the next quote or backslash in one go.
            let run = rest.find(['"', '\\']).unwrap_or(rest.len());
            out.push_str(&rest[..run]);
            self.pos += run;
            match self.peek() {
                None => return Err(self.error(start, start + 1, "string is never closed")),
                Some(b'"') => {
                    self.pos += 1;
                    return Ok(Value::new(ValueKind::Str(out), Span::new(start, self.pos)));
                }
                _ => out.push(self.escape()?),
            }
        }
    }

    fn char_literal(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        self.pos += 1;
        let c = match self.src[self.pos..].chars().next() {
            None => return Err(self.error(start, start + 1, "character literal is never closed")),
            Some('\\') => self.escape()?,
            Some(c) => {
                self.pos += c.len_utf8();
                c
            }
        };
        if self.peek() != Some(b'\'') {
            return Err(self.error(start, self.pos, "character literal must hold exactly one character"));
        }
        self.pos += 1;
        Ok(Value::new(ValueKind::Str(c.to_string()), Span::new(start, self.pos)))
    }

    /// One escape sequence, the `\` at `self.pos`.
    fn escape(&mut self) -> Result<char, SyntaxError> {
        let start = self.pos;
        self.pos += 1;
        let c = match self.peek() {
            Some(b'n') => '\n',
            Some(b't') => '\t',
            Some(b'r') => '\r',
            Some(b'0') => '\0',
            Some(b'\\') => '\\',
            Some(b'"') => '"',
            Some(b'\'') => '\'',
            Some(b'u') => {
                self.pos += 1;
                return self.unicode_escape(start);
            }
            _ => {
                let end = self.src[self.pos..].chars().next().map_or(self.pos, |c| self.pos + c.len_utf8());
                return Err(self.error(start, end, format!("unknown escape `{}`", &self.src[start..end])));
            }
        };
        self.pos += 1;
        Ok(c)
    }

    fn unicode_escape(&mut self, start: usize) -> Result<char, SyntaxError> {
        let braced = self.peek() == Some(b'{');
        if braced {
            self.pos += 1;
        }
        let digits_start = self.pos;
        while self.peek().is_some_and(|b| b.is_ascii_hexdigit()) && self.pos - digits_start < 8 {
            self.pos += 1;
        }
        let digits = &self.src[digits_start..self.pos];
        let well_formed = if braced { !digits.is_empty() && self.peek() == Some(b'}') } else { digits.len() >= 4 };
        if !well_formed {
            return Err(self.error(start, self.pos, "unicode escape must be `\\u{1F600}` or `\\u00e9`"));
        }
        if braced {
            self.pos += 1;
        } else {
            self.pos = digits_start + 4;
        }
        let hex = if braced { digits } else { &digits[..4] };
        u32::from_str_radix(hex, 16).ok().and_then(char::from_u32).ok_or_else(|| {
            self.error(start, self.pos, format!("`{}` is not a unicode scalar value", &self.src[start..self.pos]))
        })
    }

    fn raw_string(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        self.pos += 1;
        let hashes = self.bytes[self.pos..].iter().take_while(|&&b| b == b'#').count();
        self.pos += hashes;
        if self.peek() != Some(b'"') {
            return Err(self.error(start, self.pos, "expected `\"` to start the raw string"));
        }
        self.pos += 1;
        let closing: String = std::iter::once('"').chain(std::iter::repeat_n('#', hashes)).collect();
        match self.src[self.pos..].find(&closing) {
            None => Err(self.error(start, start + 1, "raw string is never closed")),
            Some(len) => {
                let text = self.src[self.pos..self.pos + len].to_string();
                self.pos += len + closing.len();
                Ok(Value::new(ValueKind::Str(text), Span::new(start, self.pos)))
            }
        }
    }

    fn number(&mut self) -> Result<Value, SyntaxError> {
        let start = self.pos;
        if matches!(self.peek(), Some(b'-' | b'+')) {
            self.pos += 1;
        }
        let radix = match (self.peek(), self.bytes.get(self.pos + 1)) {
            (Some(b'0'), Some(b'x')) => 16,
            (Some(b'0'), Some(b'b')) => 2,
            (Some(b'0'), Some(b'o')) => 8,
            _ => 10,
        };
        if radix != 10 {
            self.pos += 2;
            let digits_start = self.pos;
            while self.peek().is_some_and(|b| b.is_ascii_alphanumeric() || b == b'_') {
                self.pos += 1;
            }
            let digits: String = self.src[digits_start..self.pos].chars().filter(|&c| c != '_').collect();
            let negative = self.bytes[start] == b'-';
            return i64::from_str_radix(&format!("{}{digits}", if negative { "-" } else { "" }), radix)
                .map(|i| Value::new(ValueKind::Int(i), Span::new(start, self.pos)))
                .map_err(|e| {
                    self.error(start, self.pos, format!("invalid integer `{}`: {e}", &self.src[start..self.pos]))
                });
        }
        let mut is_float = false;
        let digits = |p: &mut Self| {
            let s = p.pos;
            while p.peek().is_some_and(|b| b.is_ascii_digit() || b == b'_') {
                p.pos += 1;
            }
            p.pos > s
        };
        let mut any = digits(self);
        if self.peek() == Some(b'.') && self.bytes.get(self.pos + 1).is_some_and(|b| b.is_ascii_digit() || !any) {
            is_float = true;
            self.pos += 1;
            any |= digits(self);
        }
        if !any {
            return Err(self.error_here("expected digits"));
        }
        if matches!(self.peek(), Some(b'e' | b'E')) {
            is_float = true;
            self.pos += 1;
            if matches!(self.peek(), Some(b'-' | b'+')) {
                self.pos += 1;
            }
            if !digits(self) {
                return Err(self.error_here("expected exponent digits"));
            }
        }
        if self.peek().is_some_and(is_ident_char) {
            return Err(self.error_here("unexpected character in number"));
        }
        let text: String = self.src[start..self.pos].chars().filter(|&c| c != '_').collect();
        let span = Span::new(start, self.pos);
        if is_float {
            text.parse::<f64>()
                .map(|f| Value::new(ValueKind::Float(f), span))
                .map_err(|e| self.error(start, self.pos, format!("invalid number `{text}`: {e}")))
        } else {
            text.parse::<i64>()
                .map(|i| Value::new(ValueKind::Int(i), span))
                .map_err(|e| self.error(start, self.pos, format!("invalid integer `{text}`: {e}")))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kind(text: &str) -> ValueKind {
        parse(text).unwrap_or_else(|e| panic!("{text}: {e:?}")).kind
    }
    fn s(x: &str) -> ValueKind {
        ValueKind::Str(x.into())
    }

    #[test]
    fn scalars() {
        assert_eq!(kind("42"), ValueKind::Int(42));
        assert_eq!(kind("-7"), ValueKind::Int(-7));
        assert_eq!(kind("+1_000"), ValueKind::Int(1000));
        assert_eq!(kind("0x1F"), ValueKind::Int(31));
        assert_eq!(kind("-0x10"), ValueKind::Int(-16));
        assert_eq!(kind("0b101"), ValueKind::Int(5));
        assert_eq!(kind("0o17"), ValueKind::Int(15));
        assert_eq!(kind("1.5"), ValueKind::Float(1.5));
        assert_eq!(kind("-2e3"), ValueKind::Float(-2000.0));
        assert_eq!(kind("1.25E-2"), ValueKind::Float(0.0125));
        assert_eq!(kind(".5"), ValueKind::Float(0.5));
        assert_eq!(kind("true"), ValueKind::Bool(true));
        assert_eq!(kind("false"), ValueKind::Bool(false));
        assert_eq!(kind("None"), ValueKind::Unit);
        assert_eq!(kind("()"), ValueKind::Unit);
        assert_eq!(kind("Some(3)"), ValueKind::Int(3));
        assert_eq!(kind("lanczos3"), s("lanczos3"));
        assert_eq!(kind(r#""a\"b\\c\n\u{e9}\u00e9""#), s("a\"b\\c\né\u{e9}"));
        assert_eq!(kind(r##"r#"raw "quoted" \n"#"##), s("raw \"quoted\" \\n"));
        assert_eq!(kind("'x'"), s("x"));
        assert_eq!(kind("\"héllo wörld\""), s("héllo wörld"));
        assert_eq!(kind("\u{feff}\r\n 7 \r\n"), ValueKind::Int(7));
    }

    #[test]
    fn containers_comments_and_trailing_commas() {
        let v = parse("/* a /* nested */ comment */ (a: 1, // line\n b: [1, 2.0,], c: {\"k\": (1, 2)},)").unwrap();
        let ValueKind::Map(entries) = &v.kind else { panic!("{v:?}") };
        let keys: Vec<_> = entries.iter().map(|(k, _)| k.as_str().unwrap()).collect();
        assert_eq!(keys, ["a", "b", "c"]);
        let ValueKind::List(items) = &entries[1].1.kind else { panic!() };
        let kinds: Vec<_> = items.iter().map(|v| v.kind.clone()).collect();
        assert_eq!(kinds, [ValueKind::Int(1), ValueKind::Float(2.0)]);
        let ValueKind::Map(inner) = &entries[2].1.kind else { panic!() };
        assert!(matches!(&inner[0].1.kind, ValueKind::List(items) if items.len() == 2));
        // Named structs keep their fields, the name is dropped.
        assert!(matches!(kind("Point(x: 1, y: 2)"), ValueKind::Map(e) if e.len() == 2));
    }

    #[test]
    fn spans_are_byte_ranges_of_each_value_and_key() {
        let text = "{ \"photo\": (kind: \"resize\", n: 12) }";
        let v = parse(text).unwrap();
        let ValueKind::Map(entries) = &v.kind else { panic!() };
        let (k, node) = &entries[0];
        assert_eq!(&text[k.span.start..k.span.end], "\"photo\"");
        assert_eq!(&text[node.span.start..node.span.end], "(kind: \"resize\", n: 12)");
        let kind = node.field("kind").unwrap();
        assert_eq!(&text[kind.span.start..kind.span.end], "\"resize\"");
        let n = node.field("n").unwrap();
        assert_eq!(&text[n.span.start..n.span.end], "12");
    }

    #[test]
    fn duplicate_keys_are_kept() {
        let ValueKind::Map(entries) = kind("{ \"a\": 1, \"a\": 2 }") else { panic!() };
        assert_eq!(entries.len(), 2);
    }

    #[test]
    fn syntax_errors_have_spans_and_messages() {
        let e = parse("(a: 1 b: 2)").unwrap_err();
        assert_eq!((e.span, e.message.as_str()), (Span::new(6, 7), "expected `,` or `)`: found `b`"));
        let e = parse("\"abc").unwrap_err();
        assert_eq!((e.span.start, e.message.as_str()), (0, "string is never closed"));
        let e = parse("[1, 2").unwrap_err();
        assert_eq!(e.message, "expected `,` or `]`: found the end of the file");
        let e = parse("\"\\q\"").unwrap_err();
        assert_eq!(e.message, "unknown escape `\\q`");
        let e = parse("99999999999999999999").unwrap_err();
        assert!(e.message.starts_with("invalid integer"), "{}", e.message);
        let e = parse("(a: 1) x").unwrap_err();
        assert_eq!(e.span, Span::new(7, 8));
        assert!(parse("/* open").is_err());
        assert!(parse("12abc").is_err());
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let deep = "[".repeat(100_000);
        let e = parse(&deep).unwrap_err();
        assert!(e.message.contains("nested more than 128 levels"), "{}", e.message);
        let ok = format!("{}1{}", "[".repeat(MAX_DEPTH - 1), "]".repeat(MAX_DEPTH - 1));
        assert!(parse(&ok).is_ok());
        let deep_some = "Some(".repeat(10_000);
        assert!(parse(&deep_some).is_err());
    }

    #[test]
    fn random_bytes_and_truncations_never_panic() {
        let valid = r##"( params: { "c": "#3060ff", "n": 1.5e3 }, nodes: { "a": (kind: "resize", inputs: { "image": "b.image" }, params: (width: Some(256), f: lanczos3, l: [1, 'x', r"raw"])) } ) // end"##;
        for cut in 0..=valid.len() {
            if valid.is_char_boundary(cut) {
                let _ = parse(&valid[..cut]);
            }
        }
        // A small deterministic LCG: no dependency, same bytes every run.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let alphabet = b"()[]{}:,\"'\\/*#r-+.0123456789eExu_abcSomeNonetrue \n\t";
        for _ in 0..3000 {
            let mut bytes = valid.as_bytes().to_vec();
            for _ in 0..1 + next() % 6 {
                let at = next() % bytes.len();
                match next() % 3 {
                    0 => bytes[at] = alphabet[next() % alphabet.len()],
                    1 => bytes.insert(at, (next() % 256) as u8),
                    _ => {
                        bytes.remove(at);
                    }
                }
            }
            let text = String::from_utf8_lossy(&bytes);
            if let Err(e) = parse(&text) {
                assert!(e.span.start <= e.span.end && e.span.end <= text.len(), "{e:?}");
                assert!(text.is_char_boundary(e.span.start) && text.is_char_boundary(e.span.end), "{e:?}");
            }
        }
    }
}
