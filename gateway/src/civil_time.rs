//! Civil time as the protocols write it, from Unix seconds (no time zone database: UTC,
//! and local time by a given offset).

/// `2026-12-17T18:30:05.1234567Z` from Unix seconds (ASCOM's UTCDate form).
pub fn iso8601(unix: f64) -> String {
    let secs = unix.floor();
    let frac = ((unix - secs) * 1e7).round().min(9_999_999.0) as u64;
    let secs = secs as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil from days (Howard Hinnant's algorithm), proleptic Gregorian.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{frac:07}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_are_iso_8601() {
        assert_eq!(iso8601(0.0), "1970-01-01T00:00:00.0000000Z");
        assert_eq!(iso8601(951_782_400.25), "2000-02-29T00:00:00.2500000Z");
        assert_eq!(iso8601(1_797_523_199.75), "2026-12-17T15:59:59.7500000Z");
    }
}
