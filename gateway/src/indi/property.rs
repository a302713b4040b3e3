//! INDI properties: vectors of numbers, switches, texts or lights, with their state,
//! permission and rule, and the `def*Vector` / `set*Vector` messages that describe and update
//! them. Pure.

use std::fmt::Write as _;

use super::xml::escape;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Idle,
    Ok,
    Busy,
    Alert,
}

impl State {
    pub fn as_str(self) -> &'static str {
        match self {
            State::Idle => "Idle",
            State::Ok => "Ok",
            State::Busy => "Busy",
            State::Alert => "Alert",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Perm {
    Ro,
    Rw,
}

/// How many switches of a vector may be on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    OneOfMany,
    AtMostOne,
    AnyOfMany,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Value, printf format (`%010.6m` is INDI's sexagesimal), min, max, step.
    Number {
        value: f64,
        format: &'static str,
        min: f64,
        max: f64,
        step: f64,
    },
    Switch(bool),
    Text(String),
    Light(State),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub name: &'static str,
    pub label: &'static str,
    pub value: Value,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Number,
    Switch,
    Text,
    Light,
}

impl Kind {
    fn tag(self) -> &'static str {
        match self {
            Kind::Number => "Number",
            Kind::Switch => "Switch",
            Kind::Text => "Text",
            Kind::Light => "Light",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Vector {
    pub name: &'static str,
    pub label: &'static str,
    pub group: &'static str,
    pub kind: Kind,
    pub perm: Perm,
    pub rule: Rule,
    pub state: State,
    pub members: Vec<Member>,
}

impl Vector {
    pub fn new(
        name: &'static str,
        label: &'static str,
        group: &'static str,
        kind: Kind,
        perm: Perm,
    ) -> Self {
        Self {
            name,
            label,
            group,
            kind,
            perm,
            rule: Rule::OneOfMany,
            state: State::Idle,
            members: Vec::new(),
        }
    }

    pub fn rule(mut self, r: Rule) -> Self {
        self.rule = r;
        self
    }

    pub fn number(
        mut self,
        name: &'static str,
        label: &'static str,
        format: &'static str,
        (min, max, step): (f64, f64, f64),
        value: f64,
    ) -> Self {
        self.members.push(Member {
            name,
            label,
            value: Value::Number {
                value,
                format,
                min,
                max,
                step,
            },
        });
        self
    }

    pub fn switch(mut self, name: &'static str, label: &'static str, on: bool) -> Self {
        self.members.push(Member {
            name,
            label,
            value: Value::Switch(on),
        });
        self
    }

    pub fn text(mut self, name: &'static str, label: &'static str, value: &str) -> Self {
        self.members.push(Member {
            name,
            label,
            value: Value::Text(value.to_string()),
        });
        self
    }

    pub fn light(mut self, name: &'static str, label: &'static str, s: State) -> Self {
        self.members.push(Member {
            name,
            label,
            value: Value::Light(s),
        });
        self
    }

    pub fn member(&self, name: &str) -> Option<&Member> {
        self.members.iter().find(|m| m.name == name)
    }

    /// Set a number member's value (unchanged if there is no such member).
    pub fn set_number(&mut self, name: &str, v: f64) {
        for m in &mut self.members {
            if m.name == name
                && let Value::Number { value, .. } = &mut m.value
            {
                *value = v;
            }
        }
    }

    pub fn number_of(&self, name: &str) -> Option<f64> {
        match self.member(name)?.value {
            Value::Number { value, .. } => Some(value),
            _ => None,
        }
    }

    /// Turn on `name` alone (a one-of-many choice).
    pub fn choose(&mut self, name: &str) {
        for m in &mut self.members {
            if let Value::Switch(on) = &mut m.value {
                *on = m.name == name;
            }
        }
    }

    /// The switch that is on, if any.
    pub fn chosen(&self) -> Option<&'static str> {
        self.members
            .iter()
            .find(|m| m.value == Value::Switch(true))
            .map(|m| m.name)
    }

    pub fn set_text(&mut self, name: &str, v: &str) {
        for m in &mut self.members {
            if m.name == name
                && let Value::Text(t) = &mut m.value
            {
                *t = v.to_string();
            }
        }
    }

    /// `defXVector`: the property and its members, for `getProperties`.
    pub fn def(&self, device: &str, timestamp: &str) -> String {
        let tag = self.kind.tag();
        let mut s = format!(
            "<def{tag}Vector device=\"{}\" name=\"{}\" label=\"{}\" group=\"{}\" state=\"{}\"",
            escape(device),
            self.name,
            escape(self.label),
            escape(self.group),
            self.state.as_str()
        );
        if self.kind != Kind::Light {
            let perm = match self.perm {
                Perm::Ro => "ro",
                Perm::Rw => "rw",
            };
            let _ = write!(s, " perm=\"{perm}\" timeout=\"60\"");
        }
        if self.kind == Kind::Switch {
            let rule = match self.rule {
                Rule::OneOfMany => "OneOfMany",
                Rule::AtMostOne => "AtMostOne",
                Rule::AnyOfMany => "AnyOfMany",
            };
            let _ = write!(s, " rule=\"{rule}\"");
        }
        let _ = writeln!(s, " timestamp=\"{timestamp}\">");
        for m in &self.members {
            let _ = write!(
                s,
                "  <def{tag} name=\"{}\" label=\"{}\"",
                m.name,
                escape(m.label)
            );
            if let Value::Number {
                format,
                min,
                max,
                step,
                ..
            } = &m.value
            {
                let _ = write!(
                    s,
                    " format=\"{format}\" min=\"{min}\" max=\"{max}\" step=\"{step}\""
                );
            }
            let _ = writeln!(s, ">{}</def{tag}>", member_value(&m.value));
        }
        let _ = writeln!(s, "</def{tag}Vector>");
        s
    }

    /// `setXVector`: the current values and state, with an optional message.
    pub fn set(&self, device: &str, timestamp: &str, message: Option<&str>) -> String {
        let tag = self.kind.tag();
        let mut s = format!(
            "<set{tag}Vector device=\"{}\" name=\"{}\" state=\"{}\" timestamp=\"{timestamp}\"",
            escape(device),
            self.name,
            self.state.as_str()
        );
        if let Some(m) = message {
            let _ = write!(s, " message=\"{}\"", escape(m));
        }
        s.push_str(">\n");
        for m in &self.members {
            let _ = writeln!(
                s,
                "  <one{tag} name=\"{}\">{}</one{tag}>",
                m.name,
                member_value(&m.value)
            );
        }
        let _ = writeln!(s, "</set{tag}Vector>");
        s
    }
}

fn member_value(v: &Value) -> String {
    match v {
        Value::Number { value, .. } => format!("{value}"),
        Value::Switch(on) => if *on { "On" } else { "Off" }.to_string(),
        Value::Text(t) => escape(t),
        Value::Light(s) => s.as_str().to_string(),
    }
}

/// `<message>`: a line for the client's log.
pub fn message(device: &str, timestamp: &str, text: &str) -> String {
    format!(
        "<message device=\"{}\" timestamp=\"{timestamp}\" message=\"{}\"/>\n",
        escape(device),
        escape(text)
    )
}

#[cfg(test)]
mod tests {
    use super::super::xml::XmlStream;
    use super::*;

    #[test]
    fn def_and_set_messages_parse_back_with_their_values() {
        let mut v = Vector::new(
            "EQUATORIAL_EOD_COORD",
            "Eq. Coordinates",
            "Main Control",
            Kind::Number,
            Perm::Rw,
        )
        .number("RA", "RA (hh:mm:ss)", "%010.6m", (0.0, 24.0, 0.0), 5.5)
        .number(
            "DEC",
            "DEC (dd:mm:ss)",
            "%010.6m",
            (-90.0, 90.0, 0.0),
            -5.25,
        );
        v.state = State::Busy;
        let mut out = Vec::new();
        let mut s = XmlStream::default();
        s.push(
            v.def("Torus Mount", "2026-12-17T22:00:00").as_bytes(),
            &mut out,
        )
        .expect("def");
        v.set_number("RA", 6.0);
        s.push(
            v.set(
                "Torus Mount",
                "2026-12-17T22:00:01",
                Some("slewing <to> it"),
            )
            .as_bytes(),
            &mut out,
        )
        .expect("set");
        assert_eq!(out[0].name, "defNumberVector");
        assert_eq!(out[0].attr("perm"), Some("rw"));
        assert_eq!(out[0].attr("state"), Some("Busy"));
        assert_eq!(out[0].children[1].attr("format"), Some("%010.6m"));
        assert_eq!(out[0].children[1].text, "-5.25");
        assert_eq!(out[1].name, "setNumberVector");
        assert_eq!(out[1].attr("message"), Some("slewing <to> it"));
        assert_eq!(out[1].children[0].text, "6");
        let mut sw = Vector::new(
            "TELESCOPE_PARK",
            "Parking",
            "Main Control",
            Kind::Switch,
            Perm::Rw,
        )
        .switch("PARK", "Park", true)
        .switch("UNPARK", "Unpark", false);
        sw.choose("UNPARK");
        assert_eq!(sw.chosen(), Some("UNPARK"));
        let d = sw.def("Torus Mount", "t");
        assert!(
            d.contains("rule=\"OneOfMany\"") && d.contains(">On</defSwitch>"),
            "{d}"
        );
    }
}
