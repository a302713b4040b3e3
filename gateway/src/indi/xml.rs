//! INDI's XML as a stream of elements: a client sends top-level elements one after another
//! with no document around them (`<getProperties version='1.7'/>`, `<newNumberVector …>…`).
//! This is the subset INDI uses — elements, attributes in either quote, text, the five
//! predefined entities and numeric character references; an XML declaration or comment
//! between elements is skipped. No DTDs, no CDATA, no namespaces. Pure: bytes in, elements
//! out, and the writer's escaping.

use std::fmt::Write as _;

/// The largest element accepted, bytes (INDI's biggest client message, a text vector, is far
/// smaller; BLOBs are not accepted from clients here).
pub const MAX_ELEMENT: usize = 64 * 1024;
/// Nesting deeper than this is not INDI.
const MAX_DEPTH: usize = 8;

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Element {
    pub name: String,
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Element>,
    /// The text directly inside (trimmed).
    pub text: String,
}

impl Element {
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum XmlError {
    #[error("an element longer than {MAX_ELEMENT} bytes")]
    TooLong,
    #[error("malformed XML at byte {at}: {what}")]
    Malformed { at: usize, what: &'static str },
    #[error("nesting deeper than {MAX_DEPTH}")]
    TooDeep,
    #[error("not UTF-8")]
    Utf8,
}

/// Splits a byte stream into top-level elements, across reads.
#[derive(Debug, Default)]
pub struct XmlStream {
    buf: Vec<u8>,
}

impl XmlStream {
    /// Add bytes; every whole element now available goes to `out`. After an error the stream
    /// cannot resynchronise (XML has no frame marks): the connection should end.
    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Element>) -> Result<(), XmlError> {
        self.buf.extend_from_slice(bytes);
        loop {
            let mut p = Parser {
                s: &self.buf,
                at: 0,
            };
            if !p.skip_misc()? {
                // A declaration or comment not yet ended.
                if self.buf.len() > MAX_ELEMENT {
                    return Err(XmlError::TooLong);
                }
                return Ok(());
            }
            if p.at == self.buf.len() {
                self.buf.clear();
                return Ok(());
            }
            match p.element(0) {
                Ok(e) => {
                    let used = p.at;
                    self.buf.drain(..used);
                    out.push(e);
                }
                Err(Step::Incomplete) => {
                    if self.buf.len() > MAX_ELEMENT {
                        return Err(XmlError::TooLong);
                    }
                    // Drop what came before the element (whitespace, comments).
                    return Ok(());
                }
                Err(Step::Bad(e)) => return Err(e),
            }
        }
    }
}

enum Step {
    Incomplete,
    Bad(XmlError),
}

impl From<XmlError> for Step {
    fn from(e: XmlError) -> Self {
        Step::Bad(e)
    }
}

struct Parser<'a> {
    s: &'a [u8],
    at: usize,
}

impl Parser<'_> {
    fn bad(&self, what: &'static str) -> Step {
        Step::Bad(XmlError::Malformed { at: self.at, what })
    }

    fn peek(&self) -> Result<u8, Step> {
        self.s.get(self.at).copied().ok_or(Step::Incomplete)
    }

    fn starts(&self, lit: &[u8]) -> Result<bool, Step> {
        let rest = &self.s[self.at.min(self.s.len())..];
        if rest.len() < lit.len() {
            return if lit.starts_with(rest) {
                Err(Step::Incomplete)
            } else {
                Ok(false)
            };
        }
        Ok(rest.starts_with(lit))
    }

    fn skip_ws(&mut self) {
        while self.s.get(self.at).is_some_and(|b| b.is_ascii_whitespace()) {
            self.at += 1;
        }
    }

    /// Whitespace, XML declarations and comments between elements; false if one is not yet
    /// complete.
    fn skip_misc(&mut self) -> Result<bool, XmlError> {
        loop {
            self.skip_ws();
            let rest = &self.s[self.at..];
            if rest.len() < 4
                && (b"<?".starts_with(rest) || b"<!--".starts_with(rest))
                && !rest.is_empty()
            {
                return Ok(false);
            }
            let end = if rest.starts_with(b"<?") {
                find(rest, b"?>").map(|i| i + 2)
            } else if rest.starts_with(b"<!--") {
                find(rest, b"-->").map(|i| i + 3)
            } else {
                return match rest.first() {
                    None | Some(b'<') => Ok(true),
                    Some(_) => Err(XmlError::Malformed {
                        at: self.at,
                        what: "text outside an element",
                    }),
                };
            };
            match end {
                Some(n) => self.at += n,
                None => return Ok(false),
            }
        }
    }

    fn name(&mut self) -> Result<String, Step> {
        let start = self.at;
        while {
            let b = self.peek()?;
            b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.' | b':')
        } {
            self.at += 1;
        }
        if self.at == start {
            return Err(self.bad("a name expected"));
        }
        std::str::from_utf8(&self.s[start..self.at])
            .map(str::to_string)
            .map_err(|_| Step::Bad(XmlError::Utf8))
    }

    fn element(&mut self, depth: usize) -> Result<Element, Step> {
        if depth > MAX_DEPTH {
            return Err(Step::Bad(XmlError::TooDeep));
        }
        if self.peek()? != b'<' {
            return Err(self.bad("'<' expected"));
        }
        self.at += 1;
        let mut e = Element {
            name: self.name()?,
            ..Element::default()
        };
        loop {
            self.skip_ws();
            match self.peek()? {
                b'/' => {
                    self.at += 1;
                    if self.peek()? != b'>' {
                        return Err(self.bad("'>' expected after '/'"));
                    }
                    self.at += 1;
                    return Ok(e);
                }
                b'>' => {
                    self.at += 1;
                    break;
                }
                _ => {
                    let k = self.name()?;
                    self.skip_ws();
                    if self.peek()? != b'=' {
                        return Err(self.bad("'=' expected after an attribute name"));
                    }
                    self.at += 1;
                    self.skip_ws();
                    let q = self.peek()?;
                    if q != b'\'' && q != b'"' {
                        return Err(self.bad("a quoted attribute value expected"));
                    }
                    self.at += 1;
                    let start = self.at;
                    while self.peek()? != q {
                        if self.s[self.at] == b'<' {
                            return Err(self.bad("'<' in an attribute value"));
                        }
                        self.at += 1;
                    }
                    let v = unescape(&self.s[start..self.at], start)?;
                    self.at += 1;
                    if e.attrs.iter().any(|(n, _)| *n == k) {
                        return Err(self.bad("an attribute given twice"));
                    }
                    e.attrs.push((k, v));
                }
            }
        }
        // Content: text and children, then the end tag.
        let mut text = String::new();
        loop {
            let start = self.at;
            while self.peek()? != b'<' {
                self.at += 1;
            }
            text.push_str(&unescape(&self.s[start..self.at], start)?);
            if self.starts(b"</")? {
                self.at += 2;
                let end = self.name()?;
                self.skip_ws();
                if self.peek()? != b'>' {
                    return Err(self.bad("'>' expected in an end tag"));
                }
                self.at += 1;
                if end != e.name {
                    return Err(self.bad("an end tag that does not match"));
                }
                e.text = text.trim().to_string();
                return Ok(e);
            }
            if self.starts(b"<!--")? {
                match find(&self.s[self.at..], b"-->") {
                    Some(n) => self.at += n + 3,
                    None => return Err(Step::Incomplete),
                }
                continue;
            }
            e.children.push(self.element(depth + 1)?);
        }
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// Text or an attribute value with its entities replaced.
fn unescape(raw: &[u8], at: usize) -> Result<String, Step> {
    let s = std::str::from_utf8(raw).map_err(|_| Step::Bad(XmlError::Utf8))?;
    if !s.contains('&') {
        return Ok(s.to_string());
    }
    let bad = |what| Step::Bad(XmlError::Malformed { at, what });
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        let Some(j) = rest[i..].find(';') else {
            return Err(bad("an entity without ';'"));
        };
        let ent = &rest[i + 1..i + j];
        let c = match ent {
            "lt" => '<',
            "gt" => '>',
            "amp" => '&',
            "quot" => '"',
            "apos" => '\'',
            _ => {
                let code = if let Some(h) = ent.strip_prefix("#x") {
                    u32::from_str_radix(h, 16).ok()
                } else if let Some(d) = ent.strip_prefix('#') {
                    d.parse().ok()
                } else {
                    None
                };
                code.and_then(char::from_u32)
                    .ok_or_else(|| bad("an unknown entity"))?
            }
        };
        out.push(c);
        rest = &rest[i + j + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// `s` escaped for an attribute value or text.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if c.is_control() && c != '\n' && c != '\t' => {
                let _ = write!(out, "&#{};", c as u32);
            }
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(bytes: &[u8]) -> Result<Vec<Element>, XmlError> {
        let mut s = XmlStream::default();
        let mut out = Vec::new();
        s.push(bytes, &mut out)?;
        Ok(out)
    }

    #[test]
    fn elements_split_across_reads_with_attributes_children_and_entities() {
        let text = br#"<?xml version="1.0"?>
<getProperties version='1.7'/>
<newNumberVector device="Torus Mount" name="EQUATORIAL_EOD_COORD" timestamp='2026-12-17T22:00:00'>
  <oneNumber name="RA">
   5.919
  </oneNumber><!-- a comment -->
  <oneNumber name='DEC'>7.4</oneNumber>
</newNumberVector>
<newTextVector device='Torus Mount' name='X'><oneText name='T'>a &lt;b&gt; &amp; &#233;&#x41;</oneText></newTextVector>"#;
        for chunk in [1, 7, 64, text.len()] {
            let mut s = XmlStream::default();
            let mut out = Vec::new();
            for c in text.chunks(chunk) {
                s.push(c, &mut out).expect("parse");
            }
            assert_eq!(out.len(), 3, "chunks of {chunk}");
            assert_eq!(out[0].name, "getProperties");
            assert_eq!(out[0].attr("version"), Some("1.7"));
            let v = &out[1];
            assert_eq!(v.attr("device"), Some("Torus Mount"));
            assert_eq!(v.children.len(), 2);
            assert_eq!(v.children[0].attr("name"), Some("RA"));
            assert_eq!(v.children[0].text, "5.919");
            assert_eq!(v.children[1].text, "7.4");
            assert_eq!(out[2].children[0].text, "a <b> & éA");
        }
    }

    #[test]
    fn malformed_xml_is_an_error_never_a_panic() {
        for bad in [
            &b"<a></b>"[..],
            b"hello",
            b"<a x=1/>",
            b"<a x='1' x='2'/>",
            b"<a x='<'/>",
            b"<a>&bogus;</a>",
            b"<a>&amp</a>",
            b"< a/>",
            b"<a/ >",
            b"<a>\xff</a>",
            b"<a><b><c><d><e><f><g><h><i><j></j></i></h></g></f></e></d></c></b></a>",
        ] {
            assert!(all(bad).is_err(), "{:?}", String::from_utf8_lossy(bad));
        }
        // Incomplete is not an error; too long is.
        assert_eq!(all(b"<a x='1'><b>").expect("partial"), vec![]);
        let mut s = XmlStream::default();
        let mut huge = b"<a>".to_vec();
        huge.extend(std::iter::repeat_n(b'x', MAX_ELEMENT + 10));
        assert_eq!(s.push(&huge, &mut Vec::new()), Err(XmlError::TooLong));
        let mut s = XmlStream::default();
        let mut comment = b"<!--".to_vec();
        comment.extend(std::iter::repeat_n(b'x', MAX_ELEMENT + 10));
        assert_eq!(s.push(&comment, &mut Vec::new()), Err(XmlError::TooLong));
        // Every prefix and every byte flipped of a valid message: no panic.
        let good = b"<newSwitchVector device='Torus Mount' name='TELESCOPE_PARK'><oneSwitch name='PARK'>On</oneSwitch></newSwitchVector>";
        for n in 0..good.len() {
            let _ = all(&good[..n]);
            for bit in 0..8 {
                let mut m = good.to_vec();
                m[n] ^= 1 << bit;
                let _ = all(&m);
            }
        }
    }

    #[test]
    fn escaping_round_trips() {
        let s = "a <b> & \"c\" 'd' \u{1}";
        let e = format!("<t v='{}'>{}</t>", escape(s), escape(s));
        let out = all(e.as_bytes()).expect("parse");
        assert_eq!(out[0].attr("v"), Some(s));
        assert_eq!(out[0].text, s.trim());
    }
}
