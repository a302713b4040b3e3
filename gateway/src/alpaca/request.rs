//! The Alpaca request, parsed and checked before anything acts on it: which resource, which
//! member, its parameters (GET: the query string, names case-insensitive; PUT: the
//! form-encoded body, names case-sensitive) and the client's ids. Whatever does not parse is
//! an HTTP 400 with a plain-text reason, as the Alpaca API says.

use percent_encoding::percent_decode;

/// The largest request body taken (the longest real Alpaca form is a few hundred bytes).
pub const MAX_BODY: usize = 16 * 1024;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Get,
    Put,
}

/// What a request asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Route {
    /// `/management/apiversions`
    ApiVersions,
    /// `/management/v1/description`
    Description,
    /// `/management/v1/configureddevices`
    ConfiguredDevices,
    /// `/setup`, `/setup/v1/telescope/0/setup`: the HTML page a browser is sent to.
    Setup,
    /// `/api/v1/telescope/0/<member>`, member in lower case.
    Device { member: String },
}

/// A parsed request: the route, the method, the parameters and the client's ids.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub method: Method,
    pub route: Route,
    pub params: Params,
    pub client_id: u32,
    pub client_transaction_id: u32,
}

/// A request that is not one: HTTP 400 (or 404/405/413) with this reason.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{reason}")]
pub struct BadRequest {
    pub status: u16,
    pub reason: String,
}

fn bad(reason: impl Into<String>) -> BadRequest {
    BadRequest {
        status: 400,
        reason: reason.into(),
    }
}

/// The parameters of one request.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Params {
    pairs: Vec<(String, String)>,
    /// GET: names match whatever their case; PUT: exactly.
    case_insensitive: bool,
}

impl Params {
    /// The raw value of `name`, if given.
    pub fn get(&self, name: &str) -> Option<&str> {
        self.pairs
            .iter()
            .find(|(k, _)| {
                if self.case_insensitive {
                    k.eq_ignore_ascii_case(name)
                } else {
                    k == name
                }
            })
            .map(|(_, v)| v.as_str())
    }

    fn required(&self, name: &str) -> Result<&str, BadRequest> {
        self.get(name)
            .ok_or_else(|| bad(format!("missing parameter {name}")))
    }

    /// A required number (finite).
    pub fn f64(&self, name: &str) -> Result<f64, BadRequest> {
        let v = self.required(name)?;
        match v.trim().parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(x),
            _ => Err(bad(format!("{name}={v:?} is not a finite number"))),
        }
    }

    /// A required integer.
    pub fn i64(&self, name: &str) -> Result<i64, BadRequest> {
        let v = self.required(name)?;
        v.trim()
            .parse::<i64>()
            .map_err(|_| bad(format!("{name}={v:?} is not an integer")))
    }

    /// A required boolean (`true`/`false`, any case, as .NET and Python send them).
    pub fn bool(&self, name: &str) -> Result<bool, BadRequest> {
        let v = self.required(name)?;
        match v.trim().to_ascii_lowercase().as_str() {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(bad(format!("{name}={v:?} is not True or False"))),
        }
    }

    /// A required string.
    pub fn text(&self, name: &str) -> Result<&str, BadRequest> {
        self.required(name)
    }
}

/// Decode `a=1&b=x%20y` (`+` is a space). Non-UTF-8 after decoding is refused, not replaced.
pub fn parse_form(text: &str) -> Result<Vec<(String, String)>, BadRequest> {
    let mut out = Vec::new();
    for part in text.split('&').filter(|p| !p.is_empty()) {
        let (k, v) = part.split_once('=').unwrap_or((part, ""));
        let decode = |s: &str| {
            let plus = s.replace('+', " ");
            percent_decode(plus.as_bytes())
                .decode_utf8()
                .map(|c| c.into_owned())
                .map_err(|_| bad(format!("{s:?} does not decode to UTF-8")))
        };
        out.push((decode(k)?, decode(v)?));
    }
    Ok(out)
}

/// Parse an HTTP request into an Alpaca request. `body` is the whole body (the server caps it
/// at [`MAX_BODY`]).
pub fn parse(
    method: &str,
    path: &str,
    query: Option<&str>,
    body: &[u8],
) -> Result<Request, BadRequest> {
    let method = match method {
        "GET" => Method::Get,
        "PUT" => Method::Put,
        m => {
            return Err(BadRequest {
                status: 405,
                reason: format!("method {m} is not used by Alpaca (GET reads, PUT acts)"),
            });
        }
    };
    let route = route(path)?;
    let (text, case_insensitive) = match method {
        Method::Get => (query.unwrap_or(""), true),
        Method::Put => (
            std::str::from_utf8(body).map_err(|_| bad("the request body is not UTF-8"))?,
            false,
        ),
    };
    let params = Params {
        pairs: parse_form(text)?,
        case_insensitive,
    };
    // Wrongly cased ids in a PUT are not ids (ConformU checks they are ignored, not refused).
    let id = |name: &str| -> Result<u32, BadRequest> {
        match params.get(name) {
            None => Ok(0),
            Some(v) => v.trim().parse::<u32>().map_err(|_| {
                bad(format!(
                    "{name}={v:?} is not an unsigned 32-bit integer (0..=4294967295)"
                ))
            }),
        }
    };
    let client_id = id("ClientID")?;
    let client_transaction_id = id("ClientTransactionID")?;
    Ok(Request {
        method,
        route,
        params,
        client_id,
        client_transaction_id,
    })
}

fn route(path: &str) -> Result<Route, BadRequest> {
    let parts: Vec<&str> = path.trim_end_matches('/').split('/').collect();
    let not_found = |why: String| BadRequest {
        status: 404,
        reason: why,
    };
    match parts[..] {
        ["", "management", "apiversions"] => Ok(Route::ApiVersions),
        ["", "management", "v1", "description"] => Ok(Route::Description),
        ["", "management", "v1", "configureddevices"] => Ok(Route::ConfiguredDevices),
        ["", "setup"] | ["", "setup", "v1", "telescope", "0", "setup"] => Ok(Route::Setup),
        ["", "api", version, device_type, number, member] => {
            if version != "v1" {
                return Err(bad(format!(
                    "API version {version:?}: this server speaks v1 (lower case)"
                )));
            }
            if device_type != "telescope" {
                return Err(bad(format!(
                    "device type {device_type:?}: this server has one device, a telescope (lower case)"
                )));
            }
            match number.parse::<u32>() {
                Ok(0) => {}
                Ok(n) => return Err(bad(format!("device number {n}: there is only telescope 0"))),
                Err(_) => {
                    return Err(bad(format!(
                        "device number {number:?} is not a number (telescope 0)"
                    )));
                }
            }
            if member.is_empty() || member.bytes().any(|b| !b.is_ascii_lowercase()) {
                return Err(bad(format!(
                    "member {member:?}: member names are lower-case letters"
                )));
            }
            Ok(Route::Device {
                member: member.to_string(),
            })
        }
        _ => Err(not_found(format!(
            "{path}: not an Alpaca path (/api/v1/telescope/0/<member>, /management/…)"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device(method: &str, path: &str, query: &str, body: &str) -> Result<Request, BadRequest> {
        parse(method, path, Some(query), body.as_bytes())
    }

    #[test]
    fn get_names_are_case_insensitive_and_put_names_exact() {
        let r = device(
            "GET",
            "/api/v1/telescope/0/axisrates",
            "axis=1&clientid=7&CLIENTTRANSACTIONID=9&extra=1",
            "",
        )
        .expect("parses");
        assert_eq!(r.params.i64("Axis"), Ok(1));
        assert_eq!((r.client_id, r.client_transaction_id), (7, 9));
        let r = device(
            "PUT",
            "/api/v1/telescope/0/slewtocoordinatesasync",
            "",
            "ClientTransactionID=10&ClientID=18396&RightAscension=5.5&Declination=-5.0",
        )
        .expect("parses");
        assert_eq!(r.params.f64("RightAscension"), Ok(5.5));
        assert_eq!((r.client_id, r.client_transaction_id), (18396, 10));
        // PUT: a wrongly cased parameter is missing; wrongly cased ids are ignored.
        let r = device(
            "PUT",
            "/api/v1/telescope/0/slewtocoordinatesasync",
            "",
            "clienttransactionid=10&rightascension=5.5&Declination=-5.0",
        )
        .expect("parses");
        assert_eq!(r.client_transaction_id, 0);
        assert!(r.params.f64("RightAscension").is_err());
    }

    #[test]
    fn forms_decode_percent_and_plus_and_refuse_bad_utf8() {
        assert_eq!(
            parse_form("a=x%20y+z&b=&c"),
            Ok(vec![
                ("a".into(), "x y z".into()),
                ("b".into(), "".into()),
                ("c".into(), "".into())
            ])
        );
        assert!(parse_form("a=%FF%FE").is_err());
        assert!(parse("PUT", "/api/v1/telescope/0/park", None, &[0xff, 0xfe]).is_err());
    }

    #[test]
    fn bad_paths_numbers_and_ids_are_400_with_a_reason() {
        for (path, want) in [
            ("/api/V1/telescope/0/name", 400),
            ("/api/v2/telescope/0/name", 400),
            ("/api/v1/Telescope/0/name", 400),
            ("/api/v1/camera/0/name", 400),
            ("/api/v1/telescope/1/name", 400),
            ("/api/v1/telescope/-1/name", 400),
            ("/api/v1/telescope/99999/name", 400),
            ("/api/v1/telescope/A/name", 400),
            ("/api/v1/telescope/0/Name", 400),
            ("/api/v1/telescope/0", 404),
            ("/nothing", 404),
        ] {
            let e = device("GET", path, "", "").expect_err(path);
            assert_eq!(e.status, want, "{path}: {e}");
            assert!(!e.reason.is_empty());
        }
        for q in [
            "ClientTransactionID=-1",
            "ClientTransactionID=4294967296",
            "ClientID=abc",
        ] {
            assert!(
                device("GET", "/api/v1/telescope/0/name", q, "").is_err(),
                "{q}"
            );
        }
        assert_eq!(
            device("DELETE", "/api/v1/telescope/0/name", "", "").map_err(|e| e.status),
            Err(405)
        );
    }

    #[test]
    fn values_must_parse() {
        let r = device(
            "GET",
            "/api/v1/telescope/0/x",
            "a=nan&b=1e400&c=yes&d=2.5",
            "",
        )
        .expect("parses");
        assert!(r.params.f64("a").is_err());
        assert!(r.params.f64("b").is_err());
        assert!(r.params.bool("c").is_err());
        assert!(r.params.i64("d").is_err());
        assert!(r.params.f64("missing").is_err());
    }
}
