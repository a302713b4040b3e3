//! The LX200 command set as bytes: framing a byte stream into commands, parsing each into a
//! [`Command`], and the sexagesimal forms of the replies. Pure: no I/O, no mount.
//!
//! Commands are `:` … `#`; the ACK byte 0x06 stands alone. Bytes outside a command (a `#`
//! that Stellarium sends first, line noise) are skipped. A `:` inside a command is part of it
//! (`:Sr06:45:09#`), so a partial command runs into the next and the whole is refused as a bad
//! value; the server drops a partial command that waits more than a second for its `#`
//! ([`Framer::reset`]). A command longer than [`MAX_COMMAND`] is dropped whole.
//! The degree sign may be `*`, `:`, `'` or 0xDF (Meade's own), and a space may follow the
//! command letters (Stellarium sends `:Sr 06:45:09#`).

/// The longest command accepted, bytes between `:` and `#` (the longest real one, `:SC
/// MM/DD/YY`, is 11).
pub const MAX_COMMAND: usize = 40;

/// A direction on the sky: north = +Dec, east = +RA.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    North,
    South,
    East,
    West,
}

impl Direction {
    fn of(c: u8) -> Option<Self> {
        match c {
            b'n' => Some(Self::North),
            b's' => Some(Self::South),
            b'e' => Some(Self::East),
            b'w' => Some(Self::West),
            _ => None,
        }
    }
}

/// The rate `:M<d>#` moves at, chosen by `:RG#`, `:RC#`, `:RM#`, `:RS#`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlewRate {
    Guide,
    Centering,
    Find,
    Max,
}

/// One command, with its values parsed. A set command whose value does not parse is
/// [`Command::BadValue`] (answered `0`).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// 0x06: mount type.
    Ack,
    GetRa,
    GetDec,
    GetAlt,
    GetAz,
    GetTargetRa,
    GetTargetDec,
    GetSidereal,
    /// `:U#`: toggle high/low precision (no reply).
    TogglePrecision,
    /// `:P#`: toggle precision, reply the new one in words (Meade Autostar).
    PrecisionWords,
    SetTargetRa(f64),
    SetTargetDec(f64),
    /// `:MS#`: slew to the target.
    Slew,
    /// `:CM#` (`:CMR#`): sync on the target.
    Sync,
    /// `:Q#`: stop everything.
    StopAll,
    /// `:Q<d>#`: stop motion in that direction.
    Stop(Direction),
    /// `:M<d>#`: move at the selected rate until stopped.
    Move(Direction),
    Rate(SlewRate),
    /// `:Mg<d><ms>#`: a guide pulse.
    Guide(Direction, u32),
    /// `:D#`: slewing?
    Distance,
    /// `:Gm#`: pier side.
    PierSide,
    Product,
    FirmwareVersion,
    FirmwareDate,
    FirmwareTime,
    GetLatitude,
    GetLongitude,
    /// `:GG#`: hours to add to local time for UTC.
    GetUtcOffset,
    GetLocalTime,
    GetLocalTime12,
    GetDate,
    /// `:Gc#`: 12 or 24 hour clock.
    GetClockFormat,
    /// `:GM#` … `:GP#`: a site's name.
    GetSiteName,
    /// `:GT#`: tracking rate in Meade's 60 Hz units.
    GetTrackingRate,
    SetLatitude(f64),
    /// East-positive degrees (converted from LX200's west-positive).
    SetLongitude(f64),
    /// LX200's value: hours to add to local time for UTC.
    SetUtcOffset(f64),
    SetLocalTime(u32),
    /// Month, day, year (full).
    SetDate(u32, u32, i32),
    /// `:Sw<n>#`: maximum slew rate (answered `1`, the mount's limits hold).
    SetMaxRate,
    /// `:hP#` (no reply, Meade) and `:hR#` (OnStep, `1`/`0`).
    Park,
    Unpark,
    /// `:TQ#`, `:TL#`, `:TS#`: tracking rate (no reply).
    TrackSidereal,
    TrackLunar,
    TrackSolar,
    /// `:Te#`/`:Td#` (OnStep): tracking on/off, `1`/`0`.
    TrackOn,
    TrackOff,
    /// A set command whose value does not parse or is out of range.
    BadValue(String),
    /// Not in the subset (ignored, as a Meade mount ignores what it does not know).
    Unknown(String),
}

/// What a byte stream holds: a command, or a command dropped for being too long.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    Command(Command),
    TooLong,
}

/// Splits a byte stream into frames, across reads.
#[derive(Debug, Default)]
pub struct Framer {
    /// Inside a command: its bytes so far.
    body: Option<Vec<u8>>,
    /// The command being skipped is too long: wait for its `#`.
    skipping: bool,
}

impl Framer {
    /// Forget a partial command (its client went quiet in the middle of it).
    pub fn reset(&mut self) {
        self.body = None;
        self.skipping = false;
    }

    /// Whether a command is begun and not ended.
    pub fn is_partial(&self) -> bool {
        self.body.is_some() || self.skipping
    }

    pub fn push(&mut self, bytes: &[u8], out: &mut Vec<Frame>) {
        for &b in bytes {
            match (b, &mut self.body) {
                (b':', None) if !self.skipping => self.body = Some(Vec::new()),
                (b'#', Some(body)) => {
                    let text = std::mem::take(body);
                    self.body = None;
                    out.push(Frame::Command(parse(&text)));
                }
                (b'#', None) => {
                    if std::mem::take(&mut self.skipping) {
                        out.push(Frame::TooLong);
                    }
                }
                (0x06, None) if !self.skipping => out.push(Frame::Command(Command::Ack)),
                (_, Some(body)) => {
                    if body.len() >= MAX_COMMAND {
                        self.body = None;
                        self.skipping = true;
                    } else {
                        body.push(b);
                    }
                }
                (_, None) => {}
            }
        }
    }
}

/// One command's text (between `:` and `#`).
pub fn parse(raw: &[u8]) -> Command {
    // Meade's degree sign is 0xDF: make it one ASCII separator.
    let text: String = raw
        .iter()
        .map(|&b| if b == 0xDF { '*' } else { char::from(b) })
        .collect();
    let t = text.as_str();
    let arg = |n: usize| t.get(n..).unwrap_or("").trim();
    let bad = || Command::BadValue(text.clone());
    let b = t.as_bytes();
    match t {
        "GR" => return Command::GetRa,
        "GD" => return Command::GetDec,
        "GA" => return Command::GetAlt,
        "GZ" => return Command::GetAz,
        "Gr" => return Command::GetTargetRa,
        "Gd" => return Command::GetTargetDec,
        "GS" => return Command::GetSidereal,
        "U" => return Command::TogglePrecision,
        "P" => return Command::PrecisionWords,
        "MS" => return Command::Slew,
        "CM" | "CMR" => return Command::Sync,
        "Q" => return Command::StopAll,
        "RG" => return Command::Rate(SlewRate::Guide),
        "RC" => return Command::Rate(SlewRate::Centering),
        "RM" => return Command::Rate(SlewRate::Find),
        "RS" => return Command::Rate(SlewRate::Max),
        "D" => return Command::Distance,
        "Gm" => return Command::PierSide,
        "GVP" => return Command::Product,
        "GVN" => return Command::FirmwareVersion,
        "GVD" => return Command::FirmwareDate,
        "GVT" => return Command::FirmwareTime,
        "Gt" => return Command::GetLatitude,
        "Gg" => return Command::GetLongitude,
        "GG" => return Command::GetUtcOffset,
        "GL" => return Command::GetLocalTime,
        "Ga" => return Command::GetLocalTime12,
        "GC" => return Command::GetDate,
        "Gc" => return Command::GetClockFormat,
        "GM" | "GN" | "GO" | "GP" => return Command::GetSiteName,
        "GT" => return Command::GetTrackingRate,
        "hP" => return Command::Park,
        "hR" => return Command::Unpark,
        "TQ" => return Command::TrackSidereal,
        "TL" => return Command::TrackLunar,
        "TS" => return Command::TrackSolar,
        "Te" => return Command::TrackOn,
        "Td" => return Command::TrackOff,
        _ => {}
    }
    match b {
        [b'Q', d] if Direction::of(*d).is_some() => {
            Direction::of(*d).map_or_else(bad, Command::Stop)
        }
        [b'M', d] if Direction::of(*d).is_some() => {
            Direction::of(*d).map_or_else(bad, Command::Move)
        }
        [b'M', b'g', d, ..] => match (Direction::of(*d), arg(3).parse::<u32>()) {
            (Some(d), Ok(ms)) if (1..=60_000).contains(&ms) => Command::Guide(d, ms),
            _ => bad(),
        },
        [b'S', b'r', ..] => ra(arg(2)).map_or_else(bad, Command::SetTargetRa),
        [b'S', b'd', ..] => dec(arg(2), 90.0).map_or_else(bad, Command::SetTargetDec),
        [b'S', b't', ..] => dec(arg(2), 90.0).map_or_else(bad, Command::SetLatitude),
        [b'S', b'g', ..] => longitude(arg(2)).map_or_else(bad, Command::SetLongitude),
        [b'S', b'G', ..] => utc_offset(arg(2)).map_or_else(bad, Command::SetUtcOffset),
        [b'S', b'L', ..] => clock(arg(2)).map_or_else(bad, Command::SetLocalTime),
        [b'S', b'C', ..] => date(arg(2)).map_or_else(bad, |(m, d, y)| Command::SetDate(m, d, y)),
        [b'S', b'w', ..] => Command::SetMaxRate,
        _ => Command::Unknown(text),
    }
}

/// Up to three unsigned fields split at any separator; a last field may have a fraction.
fn fields(s: &str) -> Option<Vec<f64>> {
    let parts: Vec<&str> = s.split([':', '*', '\'', '/']).collect();
    if parts.is_empty() || parts.len() > 3 {
        return None;
    }
    let mut out = Vec::with_capacity(3);
    for (i, p) in parts.iter().enumerate() {
        let last = i + 1 == parts.len();
        let ok = !p.is_empty()
            && p.chars().all(|c| c.is_ascii_digit() || (last && c == '.'))
            && p.chars().filter(|c| *c == '.').count() <= 1;
        if !ok {
            return None;
        }
        out.push(p.parse::<f64>().ok()?);
    }
    Some(out)
}

/// `HH:MM:SS`, `HH:MM.T` or `HH:MM:SS.S` → hours (0 ≤ h < 24).
pub fn ra(s: &str) -> Option<f64> {
    let f = fields(s)?;
    let h = match f[..] {
        [h, m] if m < 60.0 => h + m / 60.0,
        [h, m, sec] if m < 60.0 && m.fract() == 0.0 && sec < 60.0 => h + m / 60.0 + sec / 3600.0,
        _ => return None,
    };
    (f[0].fract() == 0.0 && h < 24.0).then_some(h)
}

/// `sDD*MM`, `sDD*MM:SS` (the sign optional) → degrees, |d| ≤ `limit`.
pub fn dec(s: &str, limit: f64) -> Option<f64> {
    let (sign, rest) = signed(s);
    let f = fields(rest)?;
    let d = match f[..] {
        [d, m] if m < 60.0 => d + m / 60.0,
        [d, m, sec] if m < 60.0 && m.fract() == 0.0 && sec < 60.0 => d + m / 60.0 + sec / 3600.0,
        _ => return None,
    };
    (f[0].fract() == 0.0 && d <= limit).then_some(sign * d)
}

fn signed(s: &str) -> (f64, &str) {
    match s.as_bytes().first() {
        Some(b'-') => (-1.0, &s[1..]),
        Some(b'+') => (1.0, &s[1..]),
        _ => (1.0, s),
    }
}

/// `DDD*MM` (0..360, west-positive, Meade) or `sDDD*MM` (OnStep) → east-positive degrees in
/// −180..=180.
pub fn longitude(s: &str) -> Option<f64> {
    let west = dec(s, 360.0)?;
    if west < -180.0 {
        return None;
    }
    let east = -west;
    Some(if east < -180.0 { east + 360.0 } else { east })
}

/// `sHH`, `sHH.H` or `sHH:MM` → hours, |h| ≤ 14.
pub fn utc_offset(s: &str) -> Option<f64> {
    let (sign, rest) = signed(s);
    let f = fields(rest)?;
    let h = match f[..] {
        [h] => h,
        [h, m] if h.fract() == 0.0 && m < 60.0 => h + m / 60.0,
        _ => return None,
    };
    (h <= 14.0).then_some(sign * h)
}

/// `HH:MM:SS` → seconds of the day.
pub fn clock(s: &str) -> Option<u32> {
    let f = fields(s)?;
    match f[..] {
        [h, m, sec]
            if h < 24.0
                && m < 60.0
                && sec < 60.0
                && [h, m, sec].iter().all(|v| v.fract() == 0.0) =>
        {
            Some((h * 3600.0 + m * 60.0 + sec) as u32)
        }
        _ => None,
    }
}

/// `MM/DD/YY` → month, day, year (YY: 2000–2099, Meade's rule for this century).
pub fn date(s: &str) -> Option<(u32, u32, i32)> {
    let f = fields(s)?;
    match f[..] {
        [m, d, y]
            if (1.0..=12.0).contains(&m)
                && (1.0..=31.0).contains(&d)
                && y < 100.0
                && [m, d, y].iter().all(|v| v.fract() == 0.0) =>
        {
            Some((m as u32, d as u32, 2000 + y as i32))
        }
        _ => None,
    }
}

/// Rounds `value` (≥ 0) in units of 1/`per` into (whole, parts) with carry.
fn split(value: f64, per: [u32; 2]) -> (u32, u32, u32) {
    let total = (value * f64::from(per[0] * per[1])).round() as u64;
    let (a, rest) = (
        total / u64::from(per[0] * per[1]),
        total % u64::from(per[0] * per[1]),
    );
    (
        a as u32,
        (rest / u64::from(per[1])) as u32,
        (rest % u64::from(per[1])) as u32,
    )
}

/// RA as `HH:MM:SS` (high precision) or `HH:MM.T` (low).
pub fn format_ra(hours: f64, high: bool) -> String {
    let h = hours.rem_euclid(24.0);
    if high {
        let (h, m, s) = split(h, [60, 60]);
        format!("{:02}:{m:02}:{s:02}", h % 24)
    } else {
        let (h, m, t) = split(h, [60, 10]);
        format!("{:02}:{m:02}.{t}", h % 24)
    }
}

/// An angle as `sDD*MM:SS` (high) or `sDD*MM` (low); `digits` for the degrees (2, or 3 for
/// longitude and azimuth), `signed` for the leading sign.
pub fn format_angle(deg: f64, high: bool, digits: usize, signed: bool) -> String {
    let sign = if deg < 0.0 { '-' } else { '+' };
    let sign = if signed {
        sign.to_string()
    } else {
        String::new()
    };
    if high {
        let (d, m, s) = split(deg.abs(), [60, 60]);
        format!("{sign}{d:0digits$}*{m:02}:{s:02}")
    } else {
        let (d, m, _) = split(deg.abs(), [60, 1]);
        format!("{sign}{d:0digits$}*{m:02}")
    }
}

/// Seconds of the day as `HH:MM:SS`.
pub fn format_clock(secs: u32) -> String {
    let s = secs % 86_400;
    format!("{:02}:{:02}:{:02}", s / 3600, s % 3600 / 60, s % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(bytes: &[u8]) -> Vec<Frame> {
        let mut f = Framer::default();
        let mut out = Vec::new();
        f.push(bytes, &mut out);
        out
    }

    fn commands(bytes: &[u8]) -> Vec<Command> {
        frames(bytes)
            .into_iter()
            .filter_map(|f| match f {
                Frame::Command(c) => Some(c),
                Frame::TooLong => None,
            })
            .collect()
    }

    #[test]
    fn a_stream_splits_into_commands_across_reads_and_noise() {
        let mut f = Framer::default();
        let mut out = Vec::new();
        f.push(b"#:G", &mut out);
        assert!(out.is_empty());
        f.push(b"R#\x06:GD#garbage:Sr 06:45:09#", &mut out);
        assert_eq!(
            out,
            vec![
                Frame::Command(Command::GetRa),
                Frame::Command(Command::Ack),
                Frame::Command(Command::GetDec),
                Frame::Command(Command::SetTargetRa(6.0 + 45.0 / 60.0 + 9.0 / 3600.0)),
            ]
        );
        // A partial command runs into the next: refused as a whole, and the stream goes on.
        let c = commands(b":Sr06:4:GR#:GD#");
        assert!(matches!(c[0], Command::BadValue(_)), "{c:?}");
        assert_eq!(c[1], Command::GetDec);
        let mut f = Framer::default();
        f.push(b":Sr06:4", &mut Vec::new());
        assert!(f.is_partial());
        f.reset();
        let mut out = Vec::new();
        f.push(b":GR#", &mut out);
        assert_eq!(out, vec![Frame::Command(Command::GetRa)]);
        // Too long: dropped whole, then the stream goes on.
        let mut long = b":".to_vec();
        long.extend(std::iter::repeat_n(b'x', 1000));
        long.extend(b"#:GD#");
        assert_eq!(
            frames(&long),
            vec![Frame::TooLong, Frame::Command(Command::GetDec)]
        );
    }

    #[test]
    fn coordinates_parse_in_every_form_clients_send() {
        let deg = |d: f64, m: f64, s: f64| d + m / 60.0 + s / 3600.0;
        assert_eq!(
            parse(b"Sr06:45:09"),
            Command::SetTargetRa(deg(6.0, 45.0, 9.0))
        );
        assert_eq!(
            parse(b"Sr06:45.2"),
            Command::SetTargetRa(deg(6.0, 45.2, 0.0))
        );
        assert_eq!(
            parse(b"Sd-16*42:58"),
            Command::SetTargetDec(-deg(16.0, 42.0, 58.0))
        );
        assert_eq!(
            parse(b"Sd -16\xDF42:58"),
            Command::SetTargetDec(-deg(16.0, 42.0, 58.0))
        );
        assert_eq!(
            parse(b"Sd+89*15"),
            Command::SetTargetDec(deg(89.0, 15.0, 0.0))
        );
        assert_eq!(
            parse(b"Sd-16:42:58"),
            Command::SetTargetDec(-deg(16.0, 42.0, 58.0))
        );
        for bad in [
            &b"Sr24:00:00"[..],
            b"Sr06:60:00",
            b"Sr6:45:9x",
            b"Sr",
            b"Sr::",
            b"Sd+91*00",
            b"Sd+45*61",
            b"Sd+4a*00",
            b"Sd--45*00",
            b"Sd+45*00:00:00",
        ] {
            assert!(matches!(parse(bad), Command::BadValue(_)), "{bad:?}");
        }
        // West-positive longitude, both Meade (0..360) and OnStep (signed) forms.
        assert_eq!(
            parse(b"Sg074*04"),
            Command::SetLongitude(-deg(74.0, 4.0, 0.0))
        );
        assert_eq!(
            parse(b"Sg+074*04"),
            Command::SetLongitude(-deg(74.0, 4.0, 0.0))
        );
        assert_eq!(
            parse(b"Sg285*56"),
            Command::SetLongitude(deg(74.0, 4.0, 0.0))
        );
        assert_eq!(
            parse(b"Sg-013*24"),
            Command::SetLongitude(deg(13.0, 24.0, 0.0))
        );
        assert_eq!(
            parse(b"St+04*35"),
            Command::SetLatitude(deg(4.0, 35.0, 0.0))
        );
        assert_eq!(parse(b"SG+05"), Command::SetUtcOffset(5.0));
        assert_eq!(parse(b"SG-05.5"), Command::SetUtcOffset(-5.5));
        assert_eq!(
            parse(b"SL21:04:05"),
            Command::SetLocalTime(21 * 3600 + 4 * 60 + 5)
        );
        assert_eq!(parse(b"SC12/17/26"), Command::SetDate(12, 17, 2026));
        assert!(matches!(parse(b"SC13/17/26"), Command::BadValue(_)));
        assert!(matches!(parse(b"SL25:00:00"), Command::BadValue(_)));
        assert_eq!(parse(b"Mgn0500"), Command::Guide(Direction::North, 500));
        assert!(matches!(parse(b"Mgn0"), Command::BadValue(_)));
        assert!(matches!(parse(b"Mgx0500"), Command::BadValue(_)));
        assert_eq!(parse(b"Qe"), Command::Stop(Direction::East));
        assert_eq!(parse(b"Mw"), Command::Move(Direction::West));
        assert!(matches!(parse(b"Xyzzy"), Command::Unknown(_)));
        assert!(matches!(parse(b"\xff\x00\x01"), Command::Unknown(_)));
    }

    #[test]
    fn replies_round_and_carry_like_a_mount() {
        assert_eq!(format_ra(6.752_5, true), "06:45:09");
        assert_eq!(format_ra(6.752_5, false), "06:45.2");
        assert_eq!(format_ra(23.999_999, true), "00:00:00");
        assert_eq!(format_angle(-16.716_11, true, 2, true), "-16*42:58");
        assert_eq!(format_angle(-16.716_11, false, 2, true), "-16*43");
        assert_eq!(format_angle(59.999_999, true, 2, true), "+60*00:00");
        assert_eq!(format_angle(74.066_7, false, 3, true), "+074*04");
        assert_eq!(format_angle(274.0, true, 3, false), "274*00:00");
        assert_eq!(format_clock(86_399), "23:59:59");
        // What is written parses back.
        for ra_h in [0.0, 5.5, 12.345_6, 23.99] {
            let back = ra(&format_ra(ra_h, true)).expect("ra");
            assert!((back - ra_h).abs() * 3600.0 <= 0.5, "{ra_h}");
        }
        for d in [-89.99, -16.716, 0.0, 45.5, 90.0] {
            let back = dec(&format_angle(d, true, 2, true), 90.0).expect("dec");
            assert!((back - d).abs() * 3600.0 <= 0.5, "{d}");
        }
    }
}
