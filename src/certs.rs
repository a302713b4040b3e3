//! `torus certs`: the observatory's own certificate authority for the campus link's TLS, and
//! the certificates it signs (the router's, the bridge's, each client's). A private CA, not a
//! public one: only certificates it signed open a session with the router, and the common name
//! of a client's certificate is its role in the router's access control.
//!
//! Keys are ECDSA P-256, written PEM (PKCS#8) with mode 0600; certificates PEM.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use serde::Serialize;
use time::{Duration, OffsetDateTime};

/// File names inside the certificate directory.
pub const CA_CERT: &str = "ca.pem";
pub const CA_KEY: &str = "ca.key";

/// When a certificate is valid.
#[derive(Debug, Clone, Copy)]
pub struct Validity {
    /// First valid day (UTC midnight); None: now, less an hour for clocks that lag.
    pub start: Option<(i32, u8, u8)>,
    pub days: u32,
}

impl Validity {
    fn range(&self) -> anyhow::Result<(OffsetDateTime, OffsetDateTime)> {
        if self.days == 0 {
            bail!("--days must be at least 1");
        }
        let from = match self.start {
            Some((y, m, d)) => {
                let month = time::Month::try_from(m).context("--start: month 1–12")?;
                let date = time::Date::from_calendar_date(y, month, d)
                    .with_context(|| format!("--start {y}-{m:02}-{d:02}: no such day"))?;
                date.midnight().assume_utc()
            }
            None => OffsetDateTime::now_utc() - Duration::hours(1),
        };
        Ok((from, from + Duration::days(i64::from(self.days))))
    }
}

/// Parse `YYYY-MM-DD`.
pub fn parse_date(s: &str) -> anyhow::Result<(i32, u8, u8)> {
    let parts: Vec<&str> = s.split('-').collect();
    let [y, m, d] = parts.as_slice() else {
        bail!("{s}: a date is YYYY-MM-DD");
    };
    let bad = || anyhow::anyhow!("{s}: a date is YYYY-MM-DD");
    Ok((
        y.parse().map_err(|_| bad())?,
        m.parse().map_err(|_| bad())?,
        d.parse().map_err(|_| bad())?,
    ))
}

/// What was written.
#[derive(Debug, Serialize)]
pub struct Issued {
    pub name: String,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
    pub not_before: String,
    pub not_after: String,
    pub hosts: Vec<String>,
}

/// A name that becomes a file name and a certificate's common name.
fn check_name(name: &str) -> anyhow::Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !name.starts_with('.');
    if !ok {
        bail!("{name:?}: a name is 1–64 letters, digits, '-', '_' or '.', not starting with '.'");
    }
    if name == "ca" {
        bail!("\"ca\" is the authority's own file name; choose another");
    }
    Ok(())
}

/// Write `text` to `path`, refusing to replace a file unless `force`, with `mode` from the
/// start (a key is never readable by others, not even for a moment).
fn write_new(path: &Path, text: &str, mode: u32, force: bool) -> anyhow::Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true);
    if force {
        o.create(true).truncate(true);
    } else {
        o.create_new(true);
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(mode);
    }
    #[cfg(not(unix))]
    let _ = mode;
    let mut f = o.open(path).with_context(|| {
        if path.exists() && !force {
            format!("{} exists (--force replaces it)", path.display())
        } else {
            format!("writing {}", path.display())
        }
    })?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    #[cfg(unix)]
    {
        // A replaced file keeps its old mode: set it.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
            .with_context(|| format!("chmod {}", path.display()))?;
    }
    Ok(())
}

fn dn(common_name: &str) -> DistinguishedName {
    let mut d = DistinguishedName::new();
    d.push(DnType::OrganizationName, "Torus observatory");
    d.push(DnType::CommonName, common_name);
    d
}

fn iso(t: OffsetDateTime) -> String {
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}Z",
        t.year(),
        u8::from(t.month()),
        t.day(),
        t.hour(),
        t.minute(),
        t.second()
    )
}

/// Make a new certificate authority in `dir`: `ca.pem` (give it to everyone) and `ca.key`
/// (keep it off the network).
pub fn make_ca(dir: &Path, validity: Validity, force: bool) -> anyhow::Result<Issued> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (from, to) = validity.range()?;
    let mut p = CertificateParams::default();
    p.distinguished_name = dn("Torus observatory CA");
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    p.not_before = from;
    p.not_after = to;
    let key = KeyPair::generate().context("generating the CA's key")?;
    let cert = p
        .self_signed(&key)
        .context("signing the CA's certificate")?;
    let (cp, kp) = (dir.join(CA_CERT), dir.join(CA_KEY));
    write_new(&kp, &key.serialize_pem(), 0o600, force)?;
    write_new(&cp, &cert.pem(), 0o644, force)?;
    Ok(Issued {
        name: "ca".into(),
        certificate: cp,
        private_key: kp,
        not_before: iso(from),
        not_after: iso(to),
        hosts: vec![],
    })
}

/// Issue `name`'s certificate from the CA in `dir`: `NAME.pem` and `NAME.key`. The common name
/// is `name` (the role the router's access control gives a client); `hosts` (DNS names or IP
/// addresses) are where a server is reached, checked by clients against the address they dial.
pub fn issue(
    dir: &Path,
    name: &str,
    hosts: &[String],
    validity: Validity,
    force: bool,
) -> anyhow::Result<Issued> {
    check_name(name)?;
    let (ca_cert, ca_key) = (dir.join(CA_CERT), dir.join(CA_KEY));
    let ca_pem = std::fs::read_to_string(&ca_cert)
        .with_context(|| format!("{} (make one with `torus certs ca`)", ca_cert.display()))?;
    torus_bridge::client::private_file(&ca_key, "the CA's key")?;
    let key_pem = std::fs::read_to_string(&ca_key)
        .with_context(|| format!("reading {}", ca_key.display()))?;
    let ca_key = KeyPair::from_pem(&key_pem)
        .map_err(|e| anyhow::anyhow!("{}: not a private key: {e}", dir.join(CA_KEY).display()))?;
    let issuer = Issuer::from_ca_cert_pem(&ca_pem, ca_key)
        .map_err(|e| anyhow::anyhow!("{}: not a certificate: {e}", ca_cert.display()))?;
    let (from, to) = validity.range()?;
    let mut sans: Vec<String> = hosts.to_vec();
    if sans.is_empty() {
        sans.push(name.to_string());
    }
    let mut p = CertificateParams::new(sans.clone())
        .map_err(|e| anyhow::anyhow!("--host {sans:?}: {e}"))?;
    p.distinguished_name = dn(name);
    p.is_ca = IsCa::ExplicitNoCa;
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    // Both: a bridge both connects to the router and may listen for clients on the mount.
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    p.use_authority_key_identifier_extension = true;
    p.not_before = from;
    p.not_after = to;
    let key = KeyPair::generate().context("generating the key")?;
    let cert = p
        .signed_by(&key, &issuer)
        .context("signing the certificate")?;
    let (cp, kp) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    write_new(&kp, &key.serialize_pem(), 0o600, force)?;
    write_new(&cp, &cert.pem(), 0o644, force)?;
    Ok(Issued {
        name: name.to_string(),
        certificate: cp,
        private_key: kp,
        not_before: iso(from),
        not_after: iso(to),
        hosts: sans,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_would_escape_the_directory_are_refused() {
        for bad in ["", "../x", "a/b", ".hidden", "ca", "a b", &"x".repeat(65)] {
            assert!(check_name(bad).is_err(), "{bad:?}");
        }
        for good in ["router", "bridge", "operator", "alice.laptop", "obs-2"] {
            check_name(good).expect(good);
        }
    }

    #[test]
    fn dates_parse_or_say_why_not() {
        assert_eq!(parse_date("2020-01-31").expect("date"), (2020, 1, 31));
        for bad in ["2020-01", "2020/01/01", "x-1-1", "2020-1-1-1"] {
            assert!(parse_date(bad).is_err(), "{bad}");
        }
        let v = Validity {
            start: Some((2020, 2, 30)),
            days: 1,
        };
        assert!(v.range().is_err());
        let v = Validity {
            start: None,
            days: 0,
        };
        assert!(v.range().is_err());
    }

    #[test]
    fn a_ca_signs_certificates_that_name_their_role_and_hosts() {
        let dir = tempfile::tempdir().expect("tempdir");
        let year = Validity {
            start: None,
            days: 365,
        };
        make_ca(dir.path(), year, false).expect("ca");
        // A second CA in the same place is refused: it would orphan every certificate.
        assert!(make_ca(dir.path(), year, false).is_err());
        let r = issue(
            dir.path(),
            "router",
            &["10.0.0.2".into(), "obs.example".into()],
            year,
            false,
        )
        .expect("router");
        assert_eq!(r.hosts, ["10.0.0.2", "obs.example"]);
        let pem = std::fs::read_to_string(&r.certificate).expect("pem");
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&r.private_key)
                .expect("key")
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        // The certificate chains to the CA and carries the role as its common name.
        let der = pem_der(&pem);
        let (_, x) = x509_parser::parse_x509_certificate(&der).expect("x509");
        let cn = x
            .subject()
            .iter_common_name()
            .next()
            .and_then(|c| c.as_str().ok());
        assert_eq!(cn, Some("router"));
        let ca_der = pem_der(&std::fs::read_to_string(dir.path().join(CA_CERT)).expect("ca"));
        let (_, ca) = x509_parser::parse_x509_certificate(&ca_der).expect("ca x509");
        x.verify_signature(Some(ca.public_key()))
            .expect("signed by the CA");
        // Issuing again replaces only with --force.
        assert!(issue(dir.path(), "router", &[], year, false).is_err());
        issue(dir.path(), "router", &[], year, true).expect("forced");
    }

    fn pem_der(pem: &str) -> Vec<u8> {
        use base64::Engine;
        let body: String = pem.lines().filter(|l| !l.starts_with("-----")).collect();
        base64::engine::general_purpose::STANDARD
            .decode(body)
            .expect("base64")
    }
}
